"""Inpainting networks (torch): DeepGIN, the gated MDFB model, the EN/DE autoencoder and the
discriminators (spec ``inpaint.md`` §2-§4). Importing this package imports torch.

The generators' config dataclasses live with their recipes in :mod:`tubeloc.inpaint.generators`
(torch-free) and are re-exported here.
"""

from __future__ import annotations

from tubeloc.inpaint.generators.deepgin import DeepGINConfig
from tubeloc.inpaint.generators.mdfb import MDFBConfig
from tubeloc.inpaint.nets.autoencoder import Autoencoder, AutoencoderConfig
from tubeloc.inpaint.nets.deepgin import DeepGIN
from tubeloc.inpaint.nets.discriminators import (
    DeepGINDiscriminator,
    DiscriminatorConfig,
    SNPatchGAN,
)
from tubeloc.inpaint.nets.layers import count_parameters
from tubeloc.inpaint.nets.mdfb import MDFBGenerator

__all__ = [
    "Autoencoder",
    "AutoencoderConfig",
    "DeepGIN",
    "DeepGINConfig",
    "DeepGINDiscriminator",
    "DiscriminatorConfig",
    "MDFBConfig",
    "MDFBGenerator",
    "SNPatchGAN",
    "count_parameters",
]
