"""Automatic person masks from mediapipe's selfie-segmentation models (optional extra).

mediapipe 0.10.14 ships two selfie-segmentation TFLite models in its wheel
(``mediapipe/modules/selfie_segmentation/selfie_segmentation{,_landscape}.tflite``; Bazarevsky et
al., Google 2021), used through its legacy ``solutions.selfie_segmentation`` API, so nothing is
downloaded. They produce a per-pixel person probability; ``> threshold`` = hole. These models are
trained on close-range people (video calls): small pedestrians far down a street are often missed,
so dilate the masks (``dilation``) and check a few frames before cleaning a whole route.

mediapipe is not a core dependency: installing 0.10.14 pulls ``opencv-contrib-python`` (which
replaces the headless OpenCV build) and ``protobuf < 5``; it is the extra
``persons = ["mediapipe==0.10.14"]``. Without it :class:`PersonSegmenter` raises a
:class:`~tubeloc.errors.DataError` naming what to install.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tubeloc.errors import DataError
from tubeloc.inpaint.mask_io import dilate

__all__ = ["PersonConfig", "PersonSegmenter", "mediapipe_available"]


def mediapipe_available() -> bool:
    """Whether ``mediapipe`` can be imported."""
    import importlib.util

    return importlib.util.find_spec("mediapipe") is not None


@dataclass(frozen=True)
class PersonConfig:
    """Person masks from mediapipe selfie segmentation."""

    model_selection: int = 0  # 0 = general 256 × 256 model (better on CamVid), 1 = landscape
    threshold: float = 0.5  # person probability above which a pixel is a hole (mediapipe demo)
    dilation: int = 0  # grow the person masks by this many px (fringes, shadows)


class PersonSegmenter:
    """``segmenter(rgb uint8 (H, W, 3)) -> bool (H, W)`` person mask (model loaded on first use)."""

    def __init__(self, config: PersonConfig) -> None:
        if config.model_selection not in (0, 1):
            raise ValueError(f"model_selection must be 0 or 1, got {config.model_selection}")
        if not 0.0 < config.threshold < 1.0:
            raise ValueError(f"threshold must be in (0, 1), got {config.threshold}")
        self.config = config
        self._model: Any = None

    def _load(self) -> Any:
        if self._model is None:
            try:
                from mediapipe.python.solutions import selfie_segmentation
            except ImportError:
                raise DataError(
                    "--persons needs mediapipe 0.10.14 (the 'persons' extra: "
                    "pip install mediapipe==0.10.14), which is not installed"
                ) from None
            self._model = selfie_segmentation.SelfieSegmentation(
                model_selection=self.config.model_selection
            )
        return self._model

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected uint8 (H, W, 3) RGB, got {rgb.dtype} {rgb.shape}")
        result = self._load().process(np.ascontiguousarray(rgb))
        probability = np.asarray(result.segmentation_mask, np.float32)
        mask = probability > self.config.threshold
        return dilate(mask, self.config.dilation) if self.config.dilation else mask

    def close(self) -> None:
        """Release the mediapipe graph (if it was loaded)."""
        if self._model is not None:
            self._model.close()
            self._model = None
