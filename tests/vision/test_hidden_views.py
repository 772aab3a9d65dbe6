"""A part hidden in one view by the mating part (the scene that deadlocked the soak on CI: b
beside a, overlapping a's silhouette in camera j only), on the default simulated rig's rendered
cameras: the estimator reports it as occluded with its last full pose and a check against the
view that still sees it, never as a measurement, and takes it back as soon as the view clears."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from daemon.cli.sim_rig_assembly import SimRig
from daemon.config import load_config
from daemon.geometry.types import Body, Cylinder
from daemon.vision.tracker import CONFIRM_OFFSET_M, HIDDEN_SEARCH_EVERY, StereoTracker
from daemon.vision.types import HiddenInViewsError, RejectReason, VisionRejectedError
from sim_backends.render import render
from tests.vision.scenes import D, perturbed_cameras

#: b's end 0.83 mm below a's and 1.86 mm off along x, beside a: camera i (looking along +y)
#: sees the two well apart; in camera j (along +x) b covers the end of a once b is less than
#: about half a diameter off in y (at 0.45 mm; at 0.40 mm a covers b's end too). Their
#: silhouettes in camera j merge below one diameter: tracked in, never searched for there.
B_X, B_Z = 1.862e-3, -3.826e-3
#: Out to the overlap and back, then still for as many frames as a hidden view waits between
#: its coarse searches (its cheap retries look where the part was when it was last seen).
PATH_Y = np.concatenate(
    [
        np.linspace(-1.10e-3, -0.45e-3, 14),
        np.linspace(-0.45e-3, -1.10e-3, 14),
        np.full(HIDDEN_SEARCH_EVERY, -1.10e-3),
    ]
)


@pytest.fixture(scope="module")
def rig():
    with SimRig(load_config(None)) as rig:  # the default: rendered, 2x2-binned, triggered
        assert rig.has_images
        yield rig


def _measure(rig: SimRig, bx: float, by: float, bz: float):
    """Move b's arm there (the stages' own dynamics), let it settle, expose and measure."""
    for name, target in (("bx", bx), ("by", by), ("bz", bz)):
        rig.axes[name].move_to(target)
    end = time.monotonic() + 30.0
    while any(rig.axes[n].moving for n in ("bx", "by", "bz")):
        assert time.monotonic() < end, "b's stages did not settle"
        time.sleep(0.01)
    rig.frame_trigger()
    frames = {name: cam.grab(timeout=5.0) for name, cam in rig.sensors.items()}
    return rig.vision.estimate(frames), rig.true_poses()


def _shifted(body: Body, delta) -> Body:
    c = body.cylinders[0]
    return Body(body.name, (Cylinder(c.base + np.asarray(delta), c.axis, c.length, c.diameter),))


def test_parts_hidden_in_one_view_are_occluded_not_measured_and_come_back(rig) -> None:
    rig.vision.reset()
    states: dict[str, list[str]] = {"a": [], "b": []}
    for by in PATH_Y:
        m, truth = _measure(rig, B_X, by, B_Z)
        where = f"by={by * 1e3:.4f} mm"
        assert m.rejected == (), f"{where}: {m.rejected}"
        for true in truth:
            name = true.name
            if name in m.bodies:
                states[name].append("seen")
                assert np.linalg.norm(m.bodies[name].cylinders[0].base - true.cylinders[0].base) < 3e-6, where
                continue
            states[name].append("hidden")
            occ = m.occluded[name]
            assert "camera j" in occ.detail and "camera i" not in occ.detail, where
            # Camera i confirms the true pose (the last full one moved by the stages' travel);
            # it refuses one moved where it can see (x, z) and cannot judge y, its viewing
            # direction: there the stages' encoders are the evidence.
            assert occ.disagreement(true) is None, where
            assert occ.disagreement(_shifted(true, (0.0, 3 * CONFIRM_OFFSET_M, 0.0))) is None, where
            for delta in ((2 * CONFIRM_OFFSET_M, 0.0, 0.0), (0.0, 0.0, 2 * CONFIRM_OFFSET_M)):
                why = occ.disagreement(_shifted(true, delta))
                assert why is not None and why.startswith("camera i sees it"), where
                # The stages' odometry slack widens the limit by exactly that much.
                assert occ.disagreement(_shifted(true, delta), 1.5 * CONFIRM_OFFSET_M) is None, where
                assert occ.disagreement(_shifted(true, delta), 0.5 * CONFIRM_OFFSET_M) is not None, where
            # Fused onto camera i: x and z come back to what it measures (the truth, to the
            # vision's accuracy); y, along its view, stays where the candidate had it.
            off = np.array([1.5 * CONFIRM_OFFSET_M, 2.5 * CONFIRM_OFFSET_M, -1.0 * CONFIRM_OFFSET_M])
            fused = occ.fused(_shifted(true, off)).cylinders[0]
            error = fused.base - true.cylinders[0].base
            assert abs(error[0]) < 1.5e-6 and abs(error[2]) < 1.5e-6, (where, error)
            assert abs(error[1] - off[1]) < 1.5e-6, (where, error)
            assert np.allclose(fused.axis, true.cylinders[0].axis)
            assert fused.length == true.cylinders[0].length
    # a: seen at first, hidden while b covers its end in camera j, seen again once b moved off;
    # b (hidden too, briefly, where a covers its end) is found again once it is clear.
    a = states["a"]
    assert a[0] == "seen" and a[-1] == "seen" and states["b"][-1] == "seen"
    assert "hidden" in a
    first, last = a.index("hidden"), len(a) - 1 - a[::-1].index("hidden")
    assert set(a[first : last + 1]) == {"hidden"}


def test_a_part_lost_in_every_view_is_rejected(rig) -> None:
    rig.vision.reset()
    m, _ = _measure(rig, B_X, -1.1e-3, B_Z)
    assert set(m.bodies) == {"a", "b"}
    m, _ = _measure(rig, B_X, -1.1e-3, B_Z + 40e-3)  # b leaves both views at once
    assert "b" not in m.bodies and "b" not in m.occluded
    assert len(m.rejected) == 1 and m.rejected[0].startswith("body b: ")


def _views(cams, objects_per_view, b: Cylinder, rng):
    imgs, offs = [], []
    for cam, objects in zip(cams, objects_per_view, strict=True):
        e = cam.project(b.base)
        x0, y0 = int(e[0]) - 320, int(e[1]) - 400
        imgs.append(render(objects, cam, (x0, y0, 640, 480), rng))
        offs.append((x0, y0))
    return imgs, offs


def test_a_view_found_again_on_something_the_other_views_contradict_stays_hidden(monkeypatch) -> None:
    rng = np.random.default_rng(17)
    cams = perturbed_cameras(rng)
    tr = StereoTracker("b", cams, D, expected_angles=[-math.pi / 2, -math.pi / 2])
    b = Cylinder((0.0, 0.0, 0.2e-3), (0.05, 0.03, 1.0), math.inf, D)
    full = tr.update(*_views(cams, [[b], [b]], b, rng))
    with pytest.raises(HiddenInViewsError) as hidden:  # gone from camera j only
        tr.update(*_views(cams, [[b], []], b, rng))
    assert set(hidden.value.hidden) == {cams[1].name} and tr.last is full
    # Camera j shows it again, but (as if it had found the mating part) the views disagree:
    # camera j stays hidden, camera i keeps its track, the last full pose stays.
    fit = tr._fit

    def contradicted(obs):
        raise VisionRejectedError(RejectReason.INCONSISTENT_VIEWS, "end points disagree by 9 px")

    monkeypatch.setattr(tr, "_fit", contradicted)
    with pytest.raises(HiddenInViewsError) as still:
        tr.update(*_views(cams, [[b], [b]], b, rng))
    assert "found again but inconsistent_views" in still.value.hidden[cams[1].name]
    assert tr.views[1].last is None and tr.views[0].last is not None and tr.last is full
    monkeypatch.setattr(tr, "_fit", fit)
    pose = tr.update(*_views(cams, [[b], [b]], b, rng))  # the next frame fits: a full pose again
    assert np.linalg.norm(pose.end - b.base) < 1e-6 and tr._hidden_frames == 0
