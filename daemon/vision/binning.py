"""Binned frames in the affine camera model.

A camera binning ``(bh, bv)`` delivers pixel (col, row) of a ROI at full-sensor offset
``(ox, oy)`` (unbinned pixels, :attr:`drivers.camera.Frame.offset`) as the mean of the full
pixels ``ox + bh*col .. ox + bh*col + bh-1`` (same for rows), whose centre is at full-sensor
``u = ox + bh*col + (bh-1)/2``. So a binned image is the image of a camera with the map
``e_b = J_b q + c_b``, ``J_b = diag(1/bh, 1/bv) J``, ``c_b = (c - (b-1)/2) / b``, whose ROI
starts at ``(ox/bh, oy/bv)`` in its own (binned) pixels. The vision works in those pixels and
reconstructs in the stage frame through the binned model, so nothing else needs to know.
"""

from __future__ import annotations

import numpy as np

from daemon.vision.camera_model import CameraModel


def binned_camera(model: CameraModel, binning: tuple[int, int]) -> CameraModel:
    """The camera model whose pixels are ``model``'s binned ``(bh, bv)`` (sensor size floored)."""
    bh, bv = (int(b) for b in binning)
    if bh < 1 or bv < 1:
        raise ValueError(f"camera {model.name!r}: binning must be >= 1, got {binning}")
    if (bh, bv) == (1, 1):
        return model
    scale = np.array([1.0 / bh, 1.0 / bv])
    J = model.J * scale[:, None]
    c = (model.c - 0.5 * (np.array([bh, bv]) - 1.0)) * scale
    return CameraModel(model.name, J, c, model.width // bh, model.height // bv)


def binned_offset(offset: tuple[float, float], binning: tuple[int, int]) -> tuple[float, float]:
    """A ROI's full-sensor offset (unbinned px) in the binned camera's pixels."""
    return (offset[0] / binning[0], offset[1] / binning[1])
