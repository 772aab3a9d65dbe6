"""Find and measure every cylinder in one image without priors (``microrig vision detect``)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from daemon.vision.coarse import coarse_search
from daemon.vision.extract import ExtractParams, refine
from daemon.vision.types import CylinderObservation, VisionRejectedError


class ImageError(ValueError):
    """An image that cannot be used: unreadable, colour, of an unsupported depth."""


def read_mono_image(path: Path | str) -> np.ndarray:
    """Read an 8- or 16-bit mono PNG or TIFF as a 2-D array (uint8 or uint16)."""
    p = Path(path)
    if not p.is_file():
        raise ImageError(f"{p}: no such file")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImageError(f"{p}: not a readable PNG or TIFF image")
    if img.ndim == 3:
        raise ImageError(f"{p}: colour image ({img.shape[2]} channels); expected a mono (greyscale) image")
    if img.ndim != 2:
        raise ImageError(f"{p}: expected a 2-D mono image, got shape {img.shape}")
    if img.dtype not in (np.uint8, np.uint16):
        raise ImageError(f"{p}: {img.dtype} pixels; expected 8- or 16-bit unsigned integers")
    if min(img.shape) < 32:
        raise ImageError(f"{p}: image of {img.shape[1]}x{img.shape[0]} px is too small")
    return img


def detect_cylinders(image: np.ndarray, params: ExtractParams | None = None) -> list[CylinderObservation]:
    """Every measurable cylinder end in ``image`` (dark parts on a bright field), sorted top to
    bottom then left to right. Candidates whose refinement is rejected are left out."""
    found: list[CylinderObservation] = []
    for cand in coarse_search(image):
        try:
            obs = refine(image, cand.prior, params)
        except VisionRejectedError:
            continue
        if any(np.linalg.norm(obs.end_px - o.end_px) < 5.0 for o in found):
            continue
        found.append(obs)
    found.sort(key=lambda o: (round(float(o.end_px[1])), float(o.end_px[0])))
    return found


def angle_deg_half_open(angle: float) -> float:
    """Degrees in (-180, 180]."""
    d = math.degrees(math.atan2(math.sin(angle), math.cos(angle)))
    return 180.0 if d <= -180.0 else d


def to_json_dict(observations: list[CylinderObservation]) -> dict:
    return {
        "cylinders": [
            {
                "end_px": [float(o.end_px[0]), float(o.end_px[1])],
                "angle_deg": angle_deg_half_open(o.angle),
                "width_px": float(o.width_px),
                "quality": round(o.quality.score, 4),
            }
            for o in observations
        ]
    }
