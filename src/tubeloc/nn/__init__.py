"""The learned descriptor network (``deep.md`` §1–2): model, HOG target, pairs, data, training.

Submodules (torch is imported by :mod:`.calc`, :mod:`.train`, :mod:`.export` and
:mod:`.weights` only when used; :mod:`.pairs`, :mod:`.hog_target` and :mod:`.data` need numpy
and OpenCV alone):

* :mod:`.calc` — the CALC-style encoder (1 064-long descriptor) and training decoder;
* :mod:`.hog_target` — CALC's 3 648-long HOG target for batches;
* :mod:`.pairs` — self-supervised pairs: perspective warp, gamma (3.26), cross-condition partner;
* :mod:`.data` — training sources: image folders, manifests, synthetic routes;
* :mod:`.train` — the training loop with checkpoints, resume and validation recall;
* :mod:`.export` — ONNX export and the torch/ONNX parity check;
* :mod:`.weights` — encoder weight files and the shipped models (``ours``, ``warp``).

The registered descriptor that runs a trained encoder is :mod:`tubeloc.describe.calc`.
"""

from __future__ import annotations

__all__ = ["calc", "data", "export", "hog_target", "pairs", "train", "weights"]
