"""The renderer against an independent silhouette: the convex hull of densely sampled rims."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.geometry.types import Cylinder
from daemon.vision.camera_model import default_rig_cameras, orthographic_camera
from sim_backends.render import RenderParams, render
from tests.depth import examples

D = 985e-6


def _hull_sd(cyl: Cylinder, cam, roi, length: float) -> np.ndarray:
    """Signed distance (px, negative inside) to the projection of the cylinder, from a convex
    hull of 20000 projected rim points per end (independent of the renderer's geometry)."""
    a = cyl.axis
    e1 = np.cross(a, [0.3, 0.5, 0.8])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    th = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    ring = cyl.radius * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2)
    pts = np.vstack([cyl.base + ring, cyl.base + length * a + ring])
    px = cam.project(pts) - np.array(roi[:2], dtype=float)
    hull = cv2.convexHull(px.astype(np.float32))
    x0, y0, w, h = roi
    out = np.empty((h, w))
    for yy in range(h):
        for xx in range(w):
            out[yy, xx] = -cv2.pointPolygonTest(hull, (float(xx), float(yy)), True)
    return out


def _clean(**kw) -> RenderParams:
    return RenderParams(noise=False, vignetting=0.0, defocus_sigma_per_m=0.0, bit_depth=16, **kw)


@pytest.mark.parametrize(
    "base, axis, length",
    [
        ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.6e-3),  # upright, finite
        ((20e-6, 10e-6, 0.0), (0.1, 0.05, 1.0), 0.6e-3),  # tilted ~6 deg, ellipses visible
        ((0.0, 0.0, 0.0), (0.6, 0.5, 0.62), 0.5e-3),  # strongly oblique to both views
    ],
)
def test_noise_free_render_matches_hull_distance(base, axis, length) -> None:
    cam = orthographic_camera("t", (0.0, 1.0, 0.0), roll=0.01)
    cyl = Cylinder(base, axis, length, D)
    # Around the far end: the side lines, their ends (corners) and the end ellipse.
    centre = cam.project(np.asarray(base) + length * np.asarray(cyl.axis))
    roi = (int(centre[0]) - 200, int(centre[1]) - 100, 400, 200)
    p = _clean(blur_sigma=1.2)
    img = render([cyl], cam, roi, None, p).astype(float) / 256.0
    sd = _hull_sd(cyl, cam, roi, length)
    sig = math.sqrt(1.2**2 + 1 / 12)
    coverage = 0.5 * np.vectorize(math.erfc)(sd / (sig * math.sqrt(2)))
    expect = p.background - (p.background - p.foreground) * coverage
    err = img - expect
    # The hull polygon's chords sit <1e-3 px inside the true outline; 16-bit rounding is 0.002 DN.
    assert np.max(np.abs(err)) < 0.1, np.max(np.abs(err))
    edge = np.abs(sd) < 3
    # As an edge position: |dI/dsd| at the edge is 170 DN * phi(0)/sigma ~ 56 DN/px.
    assert np.sqrt(np.mean(err[edge] ** 2)) / 56.0 < 1e-3


def test_semi_infinite_runs_out_of_the_roi_and_far_field_is_exact_levels() -> None:
    cam, _ = default_rig_cameras()
    cyl = Cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), math.inf, D)
    p = _clean()
    img = render([cyl], cam, (924, 700, 600, 300), None, p)
    # The part runs upward out of view: every row above the end is dark in the middle.
    centre_col = img[:, 300]
    end_row = int(cam.project(cyl.base)[1]) - 700
    assert np.all(centre_col[: end_row - 5] == round(p.foreground * 256))
    assert np.all(centre_col[end_row + 5 :] == round(p.background * 256))


def test_noise_statistics_follow_the_emva_model() -> None:
    cam, _ = default_rig_cameras()
    p = RenderParams(vignetting=0.0)
    img = render([], cam, (0, 0, 400, 300), np.random.default_rng(3), p).astype(float)
    expected = math.sqrt(p.background / p.electrons_per_dn + p.read_noise**2)
    assert abs(img.mean() - p.background) < 0.05
    assert abs(img.std() - expected) / expected < 0.03


def test_vignetting_darkens_corners_and_defocus_blurs_edges() -> None:
    cam, _ = default_rig_cameras()
    p = RenderParams(noise=False, defocus_sigma_per_m=7.0e3)
    flat = render([], cam, None, None, p).astype(float)
    assert flat[1025, 1224] > flat[0, 0] + 0.1 * p.background
    sharp = Cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), math.inf, D)
    far = Cylinder((0.0, 300e-6, 0.0), (0.0, 0.0, 1.0), math.inf, D)  # 300 um behind focus
    roi = (1224 + 100, 900, 100, 20)  # across the right edge
    prof_sharp = render([sharp], cam, roi, None, p)[10].astype(float)
    prof_far = render([far], cam, roi, None, p)[10].astype(float)
    width = [np.sum((pr > 50) & (pr < 180)) for pr in (prof_sharp, prof_far)]
    assert width[1] > width[0] + 2


@settings(max_examples=examples(30), deadline=None)
@given(
    e0=st.floats(1.0, 300.0),
    ratio=st.floats(0.01, 1.0),
    y0=st.floats(-400.0, 400.0),
    y1=st.floats(-400.0, 400.0),
)
def test_ellipse_distance_matches_dense_sampling(e0, ratio, y0, y1) -> None:
    from sim_backends.render import _ellipse_distance

    e1 = e0 * ratio
    th = np.linspace(0, 2 * np.pi, 200001)
    d = np.hypot(e0 * np.cos(th) - y0, e1 * np.sin(th) - y1)
    fine = th[np.argmin(d)] + np.linspace(-1e-4, 1e-4, 20001)  # +-3 samples, 1e-8 rad steps
    dmin = np.min(np.hypot(e0 * np.cos(fine) - y0, e1 * np.sin(fine) - y1))
    inside = (y0 / e0) ** 2 + (y1 / e1) ** 2 < 1
    got = _ellipse_distance(e0, e1, y0, y1)
    assert abs(abs(got) - dmin) < 1e-6 * e0 + 1e-9
    assert (got < 0) == inside or dmin < 1e-9
