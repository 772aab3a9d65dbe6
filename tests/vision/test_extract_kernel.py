"""The compiled caliper pass (daemon/vision/_extract_kernel.py) against the pure-numpy pass it
replaced (tests/vision/reference_extract.py), on rendered frames over poses, blur, noise,
contrast, bit depth, mating parts and occluders: the same observations to 1e-9 (px, rad, DN) and
the same rejections with the same reason and message; and its small numeric pieces against
numpy."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from daemon.geometry.types import Cylinder
from daemon.vision import _extract_kernel as k
from daemon.vision import edges
from daemon.vision.extract import ExtractParams, Prior, _full_scale, _one_pass, refine
from daemon.vision.reconstruct import cap_px
from daemon.vision.types import CylinderObservation, VisionRejectedError
from sim_backends.render import RenderParams, render
from tests.depth import examples
from tests.vision import reference_extract as ref
from tests.vision.scenes import D, perturbed_cameras

TOL = 1e-9
CAMS = perturbed_cameras(np.random.default_rng(77))


def _outcome(fn):
    try:
        return fn()
    except VisionRejectedError as e:
        return e


def _assert_same_observation(got: CylinderObservation, want: CylinderObservation) -> None:
    np.testing.assert_allclose(got.end_px, want.end_px, rtol=0, atol=TOL)
    assert abs(got.angle - want.angle) <= TOL
    assert abs(got.width_px - want.width_px) <= TOL
    assert abs(got.cap_px - want.cap_px) <= TOL
    for name in ("edge_residual_px", "end_residual_px", "contrast_dn", "blur_px", "inlier_fraction"):
        assert abs(getattr(got.quality, name) - getattr(want.quality, name)) <= TOL, name
    assert got.end_edge_px.shape == want.end_edge_px.shape
    np.testing.assert_allclose(got.end_edge_px, want.end_edge_px, rtol=0, atol=TOL)


def _assert_same(got, want) -> None:
    if isinstance(want, VisionRejectedError):
        assert isinstance(got, VisionRejectedError), f"reference rejected ({want}), the kernel accepted"
        assert (got.reason, got.detail) == (want.reason, want.detail)
    else:
        assert not isinstance(got, VisionRejectedError), f"kernel rejected ({got}), the reference accepted"
        _assert_same_observation(got, want)


def _compare(image: np.ndarray, prior: Prior, offset, known_cap: float | None) -> tuple[object, object]:
    """Both passes and both refinements; returns the kernel's (pass, refine) outcomes."""
    p = ExtractParams()
    scale = _full_scale(image)
    off = (float(offset[0]), float(offset[1]))
    got = _outcome(lambda: _one_pass(image, off, prior, p, known_cap, scale))
    want = _outcome(lambda: ref.reference_one_pass(image, np.asarray(off), prior, p, known_cap, scale))
    if isinstance(want, VisionRejectedError):
        _assert_same(got, want)
    else:
        assert not isinstance(got, VisionRejectedError), f"kernel pass rejected: {got}"
        _assert_same_observation(got[0], want[0])
        for name in ("end_px", "angle", "half_width_px", "cap_px", "blur_px", "uncertainty_px"):
            np.testing.assert_allclose(getattr(got[1], name), getattr(want[1], name), rtol=0, atol=TOL)
    got_r = _outcome(lambda: refine(image, prior, offset=offset, known_cap_px=known_cap))
    want_r = _outcome(lambda: ref.reference_refine(image, prior, offset=offset, known_cap_px=known_cap))
    _assert_same(got_r, want_r)
    return got, got_r


def _scene(
    cam_index: int,
    tilt_deg: float,
    azimuth: float,
    depth: float,
    clearance_um: float | None,
    occluder: bool,
    params: RenderParams,
    roi_shift: tuple[int, int],
    seed: int,
    side_bar: bool = False,
):
    """Part b (from above, end near the stage origin; end 520 px from the top of a 480x640 ROI,
    the calipers reach ~450 px up) in camera i or j, optionally with the mating part a below it,
    a bar across its end or a bar along one side; returns (image, offset, b, camera)."""
    cam = CAMS[cam_index]
    t = math.radians(tilt_deg)
    axis = np.array([math.sin(t) * math.cos(azimuth), math.sin(t) * math.sin(azimuth), math.cos(t)])
    b = Cylinder((depth, -depth, 0.0), axis, math.inf, D)
    objects = [b]
    if clearance_um is not None:
        objects.append(Cylinder((depth, -depth, -clearance_um * 1e-6), (0.0, 0.0, -1.0), math.inf, D))
    if occluder:
        objects.append(Cylinder((-0.8e-3, -depth - 0.3e-3, 0.0), (1.0, 0.0, 0.0), 1.6e-3, 0.3e-3))
    if side_bar:  # in front of b (for camera i), over one side edge along the whole body
        objects.append(Cylinder((depth + 0.6e-3, -depth - 0.8e-3, -0.1e-3), (0.0, 0.0, 1.0), 3e-3, 0.3e-3))
    e = cam.project(b.base)
    x0, y0 = int(e[0]) - 240 + roi_shift[0], int(e[1]) - 520 + roi_shift[1]
    image = render(objects, cam, (x0, y0, 480, 640), np.random.default_rng(seed), params)
    return image, (x0, y0), b, cam


def _prior(cam, b: Cylinder, du: float, dv: float, dang: float, hw_scale: float, blur: float, unc: float):
    e = cam.project(b.base)
    u = cam.project_direction(b.axis)
    return Prior(
        (float(e[0] + du), float(e[1] + dv)),
        math.atan2(u[1], u[0]) + dang,
        0.5 * D * cam.pixels_per_metre() * hw_scale,
        cap_px(cam, b.axis, 0.5 * D),
        blur,
        unc,
    )


@settings(max_examples=examples(150), deadline=None)
@given(
    cam_index=st.integers(0, 1),
    tilt_deg=st.floats(0.0, 12.0),
    azimuth=st.floats(0.0, 2 * math.pi),
    depth=st.floats(-250e-6, 250e-6),
    clearance_um=st.none() | st.floats(15.0, 300.0),
    occluder=st.booleans(),
    blur=st.floats(0.4, 12.0),
    read_noise=st.floats(0.0, 8.0),
    foreground=st.floats(20.0, 190.0),
    bit_depth=st.sampled_from([8, 12]),
    roi_shift=st.tuples(st.integers(-20, 20), st.integers(-130, 60)),
    du=st.floats(-4.0, 4.0),
    dv=st.floats(-4.0, 4.0),
    dang=st.floats(-0.02, 0.02),
    hw_scale=st.floats(0.97, 1.03),
    prior_blur=st.floats(0.6, 3.0),
    coarse=st.booleans(),
    known_cap=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_compiled_pass_matches_the_numpy_pass_on_rendered_frames(
    cam_index, tilt_deg, azimuth, depth, clearance_um, occluder, blur, read_noise, foreground,
    bit_depth, roi_shift, du, dv, dang, hw_scale, prior_blur, coarse, known_cap, seed,
) -> None:  # fmt: skip
    params = RenderParams(blur_sigma=blur, read_noise=read_noise, foreground=foreground, bit_depth=bit_depth)
    image, offset, b, cam = _scene(
        cam_index, tilt_deg, azimuth, depth, clearance_um, occluder, params, roi_shift, seed
    )
    prior = _prior(cam, b, du, dv, dang, hw_scale, prior_blur, 8.0 if coarse else 2.0)
    cap = cap_px(cam, b.axis, 0.5 * D) if known_cap else None
    got, got_r = _compare(image, prior, offset, cap)
    event(f"pass: {got.reason.value if isinstance(got, VisionRejectedError) else 'measured'}")
    event(f"refine: {got_r.reason.value if isinstance(got_r, VisionRejectedError) else 'accepted'}")


# Every outcome of a pass, on purpose (the property test above meets most of them by chance).
CASES = {
    "tracking": (dict(), dict(), RenderParams(), None),
    "mating part 40 um below (gap fits)": (dict(clearance_um=40.0), dict(), RenderParams(), None),
    "mating part 25 um below, untilted (level planes)": (
        dict(clearance_um=25.0, tilt_deg=0.0),
        dict(),
        RenderParams(),
        None,
    ),  # fmt: skip
    "mating part 60 um below, known cap": (dict(clearance_um=60.0), dict(), RenderParams(), "cap"),
    "tilted 10 deg, 12-bit": (dict(tilt_deg=10.0, azimuth=0.7), dict(), RenderParams(bit_depth=12), None),
    "coarse prior": (dict(), dict(du=3.0, dv=-3.0, unc=8.0), RenderParams(), None),
    "end out of view": (dict(roi_shift=(0, -115)), dict(), RenderParams(), None),
    "body out of view": (dict(roi_shift=(0, 400)), dict(), RenderParams(), None),
    "out of focus": (dict(), dict(blur=6.0, unc=8.0), RenderParams(blur_sigma=14.0), None),
    "low contrast": (dict(), dict(), RenderParams(foreground=192.0), None),
    "low contrast after the fits": (dict(), dict(), RenderParams(foreground=185.0), None),
    "occluded end": (dict(occluder=True), dict(), RenderParams(), None),
    "one side hidden": (dict(side_bar=True), dict(), RenderParams(), None),
}
EXPECTED = {
    "end out of view": "too close to the image border",
    "body out of view": "too little of the body is in view",
    "out of focus": "edge blur sigma ~",
    "low contrast": "part-to-field step",
    "occluded end": "end profiles fit",
    "one side hidden": "one side edge is hidden",
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_compiled_pass_matches_the_numpy_pass_in_every_outcome(name: str) -> None:
    scene_kw, prior_kw, params, cap_mode = CASES[name]
    kw = dict(
        cam_index=0, tilt_deg=3.0, azimuth=0.3, depth=50e-6, clearance_um=None, occluder=False,
        params=params, roi_shift=(0, 0), seed=5,
    )  # fmt: skip
    kw.update(scene_kw)
    image, offset, b, cam = _scene(**kw)
    pk = dict(du=0.7, dv=-0.4, dang=0.003, hw_scale=1.0, blur=1.2, unc=2.0)
    pk.update(prior_kw)
    prior = _prior(cam, b, **pk)
    got, _ = _compare(image, prior, offset, cap_px(cam, b.axis, 0.5 * D) if cap_mode else None)
    if name in EXPECTED:
        assert isinstance(got, VisionRejectedError) and EXPECTED[name] in got.detail, got
    else:
        assert not isinstance(got, VisionRejectedError), got


@settings(max_examples=examples(200), deadline=None)
@given(
    st.integers(1, 300).flatmap(
        lambda n: st.lists(st.floats(-1e6, 1e6, allow_subnormal=False), min_size=n, max_size=n)
    )
)
def test_kernel_sums_medians_and_linspace_are_numpys(values) -> None:
    v = np.array(values)
    assert k._sum(v) == v.sum()
    assert k._median(v) == np.median(v)
    lo, hi = float(v.min()), float(v.max())
    np.testing.assert_array_equal(k._linspace(lo, hi, len(v)), np.linspace(lo, hi, len(v)))


def test_kernel_median_of_nan_or_nothing_is_nan() -> None:
    assert math.isnan(k._median(np.array([1.0, math.nan, 2.0])))
    assert math.isnan(k._median(np.zeros(0)))


def _profiles(rng: np.random.Generator, m: int, n: int) -> tuple[np.ndarray, ...]:
    x0 = rng.uniform(2, n - 3, m)
    s = rng.uniform(0.4, 4.0, m)
    i = np.arange(n)
    steps = 0.5 * (1 + np.vectorize(math.erf)((i[None, :] - x0[:, None]) / (s[:, None] * math.sqrt(2))))
    gap = rng.random(m) < 0.4  # some turn dark again (a mating part)
    back = np.where(gap, x0 + rng.uniform(3, 10, m), np.inf)
    steps = steps - np.where(gap[:, None], 0.5 * (1 + np.vectorize(math.erf)((i - back[:, None]) / 2.0)), 0)
    prof = 30 + 170 * steps + rng.normal(0, rng.uniform(0, 8), (m, n))
    return prof, x0 + rng.normal(0, 1.5, m), s * rng.uniform(0.6, 1.5, m), back


@settings(max_examples=examples(60), deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40), st.integers(12, 40))
def test_compiled_crossings_and_fits_are_bit_identical_to_the_previous_ones(seed, m, n) -> None:
    rng = np.random.default_rng(seed)
    prof, x_init, s_init, back = _profiles(rng, m, n)
    dark = prof[:, :3].mean(axis=1)
    bright = np.full(m, 200.0) + rng.normal(0, 5, m)
    np.testing.assert_array_equal(
        edges.linear_crossings(prof, dark, bright), ref.linear_crossings(prof, dark, bright)
    )
    start = np.where(rng.random(m) < 0.2, np.nan, x_init)
    np.testing.assert_array_equal(
        edges.falling_crossings(prof, start, dark, bright), ref.falling_crossings(prof, start, dark, bright)
    )
    for levels in (True, False):
        np.testing.assert_array_equal(
            edges.fit_erf_edges(prof, x_init, s_init, dark, bright, levels, 12.0),
            ref.fit_erf_edges(prof, x_init, s_init, dark, bright, levels, 12.0),
        )
    x1 = np.clip(np.where(np.isfinite(back), back, x_init + 6), 0, n - 1)
    np.testing.assert_array_equal(
        edges.fit_gap_edges(prof, x_init, x1, s_init, dark, bright, 12.0),
        ref.fit_gap_edges(prof, x_init, x1, s_init, dark, bright, 12.0),
    )


def test_other_image_types_and_views_measure_as_their_uint8_original() -> None:
    """The pass is compiled for C-contiguous uint8, uint16 and float64 images only; anything
    else (float32, int32, a strided or read-only view) is converted losslessly first."""
    image, offset, b, cam = _scene(0, 3.0, 0.3, 50e-6, None, False, RenderParams(), (0, 0), 5)
    prior = _prior(cam, b, 0.7, -0.4, 0.003, 1.0, 1.2, 2.0)
    want = refine(image, prior, offset=offset)
    wide = np.zeros((image.shape[0], 2 * image.shape[1]), dtype=np.uint8)
    wide[:, ::2] = image
    frozen = image.copy()
    frozen.flags.writeable = False
    for other in (image.astype(np.float32), image.astype(np.int32), wide[:, ::2], frozen):
        _assert_same_observation(refine(other, prior, offset=offset), want)


def test_building_the_estimator_compiles_the_pass_for_camera_images() -> None:
    """In a fresh interpreter: nothing compiled on import, uint8 and uint16 passes compiled (or
    loaded from numba's cache) once the estimator exists, before any frame."""
    code = """
from daemon.vision import _extract_kernel as k
from daemon.vision.camera_model import default_rig_cameras
from daemon.vision.estimator import BodySpec, VisionPoseEstimator
before = len(k.one_pass.signatures)
VisionPoseEstimator(list(default_rig_cameras()), [BodySpec("b", 985e-6)])
types = sorted({(s[0].dtype.name, s[0].layout) for s in k.one_pass.signatures})
print(before, types, len(k.refit_end.signatures))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["0", "[('uint16',", "'C'),", "('uint8',", "'C')]", "1"], res.stdout
