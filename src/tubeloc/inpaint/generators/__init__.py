"""Deep inpainting generators: one recipe per model in the ``GENERATORS`` registry.

Each model is one file here holding its config dataclass and its
:class:`~tubeloc.inpaint.generators.base.GeneratorRecipe` (network builder, loss terms and
weights, discriminator, schedule, native size, default large-image strategy, shipped weights,
model card); the networks themselves live in :mod:`tubeloc.inpaint.nets`. Everything else —
``inpaint()``, the large-image strategies, ``tubeloc inpaint|clean``, training, export, the
parameter report, ``tubeloc list`` — asks the registry, never a model name.

A new model: add ``generators/<name>.py`` (its recipe registered with
``@GENERATORS.register("<name>", <Name>Config)``) and its import line below. Nothing in this
package imports torch.
"""

from __future__ import annotations

# The registration line: importing a recipe module registers its generator.
from tubeloc.inpaint.generators import deepgin, mdfb  # noqa: F401
from tubeloc.inpaint.generators.base import (
    GENERATORS,
    GeneratorRecipe,
    Outputs,
    Schedule,
    Scores,
)

__all__ = ["GENERATORS", "GeneratorRecipe", "Outputs", "Schedule", "Scores"]
