"""The daemon-facing pose estimator on rendered frames."""

from __future__ import annotations

import math

import numpy as np

from daemon.geometry.types import Cylinder
from daemon.vision.estimator import BodySpec, VisionPoseEstimator
from drivers.camera import Frame
from sim_backends.render import render
from tests.vision.scenes import D, perturbed_cameras


def _frames(cams, objects, rng, centre):
    out = {}
    for k, cam in enumerate(cams):
        e = cam.project(centre)
        x0, y0 = int(e[0]) - 384, int(e[1]) - 512
        img = render(objects, cam, (x0, y0, 768, 1024), rng)
        out[cam.name] = Frame(img, k, 0, 100.0 + k, (x0, y0))
    return out


def test_estimates_both_bodies_and_names_the_rejected_one() -> None:
    rng = np.random.default_rng(21)
    cams = perturbed_cameras(rng)
    a = Cylinder((20e-6, -30e-6, -0.1e-3), (0.03, -0.02, -1.0), math.inf, D)
    b = Cylinder((60e-6, 10e-6, 0.15e-3), (-0.05, 0.04, 1.0), math.inf, D)
    est = VisionPoseEstimator(cams, [BodySpec("a", D, axis_up=False), BodySpec("b", D, axis_up=True)])
    m = est.estimate(_frames(cams, [a, b], rng, np.zeros(3)))
    assert m.rejected == ()
    assert m.timestamp == 100.0
    for name, truth in (("a", a), ("b", b)):
        cyl = m.bodies[name].cylinders[0]
        assert np.linalg.norm(cyl.base - truth.base) < 1e-6
        assert math.degrees(math.acos(min(1.0, float(cyl.axis @ truth.axis)))) < 0.01
        assert cyl.is_semi_infinite and cyl.diameter == D
    # b leaves: a is still measured, b is named with its reason.
    m2 = est.estimate(_frames(cams, [a], rng, np.zeros(3)))
    assert set(m2.bodies) == {"a"}
    assert len(m2.rejected) == 1 and m2.rejected[0].startswith("body b: ")
    # A camera without a frame: nothing is measured.
    m3 = est.estimate({"i": _frames(cams, [a, b], rng, np.zeros(3))["i"]})
    assert m3.bodies == {} and "no frame from camera j" in m3.rejected[0]


def test_says_where_a_part_could_not_be_measured_in_the_cameras_fields() -> None:
    rng = np.random.default_rng(22)
    cams = perturbed_cameras(rng)
    b = Cylinder((0.0, 0.0, 0.15e-3), (0.0, 0.0, 1.0), math.inf, D)
    est = VisionPoseEstimator(cams, [BodySpec("b", D, axis_up=True)])
    assert est.cannot_measure("b", b.base, b.axis) is None  # no frame yet: cannot tell
    frames = _frames(cams, [b], rng, np.zeros(3))  # 768 x 1024 px ROIs centred on the origin
    assert set(est.estimate(frames).bodies) == {"b"}
    assert est.cannot_measure("b", b.base, b.axis) is None
    # 1.5 mm up, b's end is still in view but too little of the body beyond it (where the
    # side calipers go) is: the pose is named as out of the field, and the vision indeed
    # rejects it there.
    up = b.base + np.array([0.0, 0.0, 1.5e-3])
    why = est.cannot_measure("b", up, b.axis)
    assert why is not None and why.startswith("body b would leave camera ")
    assert est.cannot_measure("b", b.base + np.array([0.0, 0.0, -0.5e-3]), b.axis) is None
    est.reset()  # found afresh there (not tracked from the centre)
    m = est.estimate(_frames(cams, [Cylinder(up, b.axis, b.length, D)], rng, np.zeros(3)))
    assert "b" not in m.bodies and m.rejected and m.rejected[0].startswith("body b: ")
