"""Coarse search for cylinders (start-up, after losing track, ``vision detect``).

Downscale to ~1000 px (``INTER_AREA``) -> threshold at the lower of Otsu's level and 35 % of the
part-to-field step (a thin bright gap between two facing ends stays open) -> outer contours ->
per blob the free end (the short side of the bounding box away from the image border) -> re-fit
the box on contour points within 3 (then 1.5) half-widths of that end, so gripper jaws and
fixtures further up the body are ignored. If nothing is found the search is repeated at full
resolution. The axis is taken from ``boxPoints``, never from ``minAreaRect``'s angle field (its
convention changed between OpenCV releases). The result is a
:class:`~daemon.vision.extract.Prior` good to a few pixels and ~0.5 deg for
:func:`~daemon.vision.extract.refine`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from daemon.vision.extract import Prior


@dataclass(frozen=True)
class Candidate:
    prior: Prior
    area_px: float  #: blob area on the full-resolution scale
    free_ends: int  #: 1 for a part running out of view, 2 for one wholly in view


def _box_axis(
    points: np.ndarray, ref: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Centre, unit axis direction, length along and across it, of the min-area box. The axis
    is the box side closest to ``ref`` if given, else the long side."""
    box = cv2.boxPoints(cv2.minAreaRect(points.astype(np.float32)))
    e1 = box[1] - box[0]
    e2 = box[2] - box[1]
    l1, l2 = float(np.linalg.norm(e1)), float(np.linalg.norm(e2))
    centre = box.mean(axis=0).astype(float)
    d1 = (e1 / max(l1, 1e-9)).astype(float)
    d2 = (e2 / max(l2, 1e-9)).astype(float)
    first = l1 >= l2 if ref is None else abs(d1 @ ref) >= abs(d2 @ ref)
    return (centre, d1, l1, l2) if first else (centre, d2, l2, l1)


def grey_histogram(image: np.ndarray) -> np.ndarray:
    """Pixel count of each grey level 0..255 of a uint8 image (float64, length 256).

    One pass with no full-size temporary: ``np.std`` and ``np.percentile`` of the image each
    allocate one (~4 MB in float64 on a binned frame). Freed, such a block raises glibc's
    dynamic mmap and trim thresholds for the rest of the process, after which every malloc
    arena keeps up to twice that much free memory resident (README, "Memory over days")."""
    return cv2.calcHist([image], [0], None, [256], [0, 256]).ravel().astype(np.float64)


def histogram_std(hist: np.ndarray) -> float:
    """Population standard deviation (grey levels) of the pixels counted in ``hist``."""
    n = float(hist.sum())
    levels = np.arange(len(hist), dtype=np.float64)
    mean = float(hist @ levels) / n
    return math.sqrt(max(float(hist @ (levels - mean) ** 2) / n, 0.0))


def histogram_percentiles(hist: np.ndarray, qs: tuple[float, ...]) -> tuple[float, ...]:
    """The ``qs`` percentiles (0..100) of the pixels counted in ``hist``, interpolated between
    order statistics exactly as ``np.percentile``'s default (linear) method does."""
    cumulative = np.cumsum(hist)
    n = int(cumulative[-1])

    def order_statistic(k: int) -> float:  # the k-th smallest pixel, from 0
        return float(np.searchsorted(cumulative, k, side="right"))

    out = []
    for q in qs:
        rank = q / 100.0 * (n - 1)
        lo = math.floor(rank)
        below = order_statistic(lo)
        above = order_statistic(min(lo + 1, n - 1))
        out.append(below + (rank - lo) * (above - below))
    return tuple(out)


def _angle_diff(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def coarse_search(image: np.ndarray, **kwargs) -> list[Candidate]:
    """All cylinder-like dark blobs with a free end, best first (see :func:`_search`). When the
    downscaled pass finds nothing (two ends a few pixels apart merge), retry at full resolution."""
    h, w = image.shape
    factor = max(1, int(round(min(h, w) / 1000)))
    found = _search(image, factor, **kwargs)
    if not found and factor > 1:
        found = _search(image, 1, **kwargs)
    return found


def _search(
    image: np.ndarray,
    factor: int,
    *,
    offset: tuple[float, float] = (0, 0),
    half_width_px: float | None = None,
    expected_angle: float | None = None,
    angle_tolerance: float = math.radians(30.0),
    near_px: tuple[float, float] | None = None,
    min_aspect: float = 1.3,
) -> list[Candidate]:
    """All cylinder-like dark blobs with a free end, best first.

    Args:
        image: 2-D mono image (dark parts on a bright field), possibly an ROI at ``offset``.
        half_width_px: the known apparent half-width (diameter x calibrated scale / 2); used for
            the end window and to reject blobs of the wrong width.
        expected_angle: direction free end -> body (rad) if known; other blobs are dropped.
        near_px: predicted end position (full-sensor px); candidates are sorted by distance.
    """
    h, w = image.shape
    size = (max(1, w // factor), max(1, h // factor))
    small = image if factor == 1 else cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    if small.dtype != np.uint8:
        lo, hi = float(small.min()), float(small.max())
        small = np.clip((small.astype(np.float32) - lo) * (255.0 / max(hi - lo, 1.0)), 0, 255).astype(
            np.uint8
        )
    hist = grey_histogram(small)
    if histogram_std(hist) < 4.0:
        return []  # a flat field: Otsu would split the noise
    otsu, _ = cv2.threshold(small, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    # Below Otsu's level (35 % of the part-to-field step), so that a thin bright gap between
    # two facing ends still separates them.
    dark, bright = histogram_percentiles(hist, (2.0, 98.0))
    level = min(float(otsu), float(dark + 0.35 * (bright - dark)))
    _, mask = cv2.threshold(small, level, 255, cv2.THRESH_BINARY_INV)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    sh, sw = small.shape
    out: list[Candidate] = []
    off = np.asarray(offset, dtype=float)
    for cnt in contours:
        area = cv2.contourArea(cnt) * factor * factor
        if area < 400.0:
            continue
        pts = cnt.reshape(-1, 2).astype(float)
        centre, axis, long_len, short_len = _box_axis(pts)
        if short_len <= 0 or (long_len / short_len < min_aspect and not _touches(pts, sw, sh)):
            continue  # a round blob in the middle of the field: dust, not a cylinder
        ends = []
        for sgn in (1.0, -1.0):
            tip = centre + sgn * 0.5 * long_len * axis
            margin = 2.0
            at_border = not (margin < tip[0] < sw - 1 - margin and margin < tip[1] < sh - 1 - margin)
            ends.append((tip, -sgn * axis, at_border))
        free = [e for e in ends if not e[2]]
        if not free:
            continue
        for tip, body_dir, _ in free:
            hw_s = (half_width_px / factor) if half_width_px else 0.5 * short_len
            # Re-fit on the contour near this end only (ignores jaws and fixtures further up);
            # if the width is still wrong, something touches the body: try a shorter window.
            found = None
            for reach in (3.0, 1.5):
                fit = _end_box(pts, tip, body_dir, reach * hw_s)
                if fit is None:
                    continue
                tip2, ax2, width_full = fit[0], fit[1], fit[2] * factor
                angle = math.atan2(ax2[1], ax2[0])
                wrong_way = (
                    expected_angle is not None and _angle_diff(angle, expected_angle) > angle_tolerance
                )
                if wrong_way:
                    break
                if (
                    half_width_px
                    and abs(0.5 * width_full - half_width_px) > 0.25 * half_width_px + 2 * factor
                ):
                    continue
                found = (tip2, angle, width_full)
                break
            if found is None:
                continue
            tip2, angle, width_full = found
            end_full = (tip2 + 0.5) * factor - 0.5 + off
            hw = half_width_px if half_width_px else 0.5 * width_full
            prior = Prior(
                (float(end_full[0]), float(end_full[1])),
                angle,
                hw,
                0.0,
                1.5,
                uncertainty_px=max(8.0, 1.5 * factor),
            )
            out.append(Candidate(prior, area, len(free)))
    if near_px is not None:
        ref = np.asarray(near_px, dtype=float)
        out.sort(key=lambda c: float(np.linalg.norm(np.asarray(c.prior.end_px) - ref)))
    else:
        out.sort(key=lambda c: -c.area_px)
    return out


def _end_box(
    pts: np.ndarray, tip: np.ndarray, body_dir: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Tip (midpoint of the end), unit body direction and width of the box fitted to the contour
    points less than ``reach`` from the end along ``body_dir``."""
    along = (pts - tip) @ body_dir
    near = pts[(along > -2.0) & (along < reach)]
    if len(near) < 8:
        return None
    c2, ax2, _, _ = _box_axis(near, body_dir)
    if ax2 @ body_dir < 0:
        ax2 = -ax2
    nrm = np.array([-ax2[1], ax2[0]])
    t = (near - c2) @ ax2
    across = (near - c2) @ nrm
    tip2 = c2 + float(t.min()) * ax2 + 0.5 * (float(across.max()) + float(across.min())) * nrm
    return tip2, ax2, float(across.max()) - float(across.min())


def _touches(pts: np.ndarray, w: int, h: int) -> bool:
    return bool(
        np.any(pts[:, 0] <= 1)
        or np.any(pts[:, 1] <= 1)
        or np.any(pts[:, 0] >= w - 2)
        or np.any(pts[:, 1] >= h - 2)
    )
