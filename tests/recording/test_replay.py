"""Replay: a recording re-run through the same geometry and control law is identical; a
changed law or a tampered recording is reported at the cycle where it differs."""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from daemon.geometry import body_separations
from daemon.ports import ControlStep
from daemon.recording.recorder import McapRecorder, RecorderOptions
from daemon.recording.replay import Replayer, body_from_json, replay_file
from daemon.runtime.snapshot import (
    AxisSample,
    BodyPose,
    CycleSnapshot,
    CylinderPose,
    Goal,
    LoopTiming,
    PairSeparation,
)


class MemoryLaw:
    """A stateful stand-in law: attraction toward the goal plus a term that grows with every
    step since the last reset, so replay only matches when resets happen where the loop's did."""

    def __init__(self, gain: float = 0.3) -> None:
        self.gain = gain
        self.steps = 0
        self.resets = 0

    def reset(self) -> None:
        self.steps = 0
        self.resets += 1

    def step(self, bodies, separations, goal, period_s, axis_positions):
        self.steps += 1
        b = bodies["b"].cylinders[0].base
        u_a = np.concatenate([self.gain * (np.asarray(goal.position_m) - b), np.zeros(2)])
        u_s = np.array([1e-7 * self.steps, 0, 0, 0, 0]) * period_s / 0.02
        d = min((p.separation.distance for p in separations), default=1.0)
        u_r = np.array([0, 0, 1e-9 / max(d, 1e-6), 0, 0]) + 1e-9 * axis_positions.get("bx", 0.0)
        zero = np.zeros(5)
        return ControlStep(u_a, u_r, u_s, zero, u_a + u_r + u_s)


def make_recording(
    path: Path, law: MemoryLaw, modes: list[str], lose: frozenset[int] = frozenset()
) -> list[CycleSnapshot]:
    """Snapshots as the loop would make them with ``law``, recorded to ``path`` except the
    cycles in ``lose`` (states a recorder never got)."""
    goal = Goal((1e-3, 0.0, 2e-3))
    snaps = []
    prev_mode = None
    for cycle, mode in enumerate(modes):
        bx = 1e-4 * cycle
        a = CylinderPose((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 985e-6, math.inf)
        b = CylinderPose((bx, 0.0, 3e-3 - 1e-5 * cycle), (0.0, 0.0, 1.0), 985e-6, 10e-3)
        bodies_json = {"a": BodyPose(a.base_m, a.axis, (a,)), "b": BodyPose(b.base_m, b.axis, (b,))}
        bodies = {n: body_from_json(n, p.to_json_dict()) for n, p in bodies_json.items()}
        pairs = body_separations(list(bodies.values()))
        seps = tuple(
            PairSeparation(
                p.body_a,
                p.body_b,
                float(p.separation.distance),
                tuple(float(x) for x in p.separation.vector),
                float(p.separation.penetration),
                str(p.separation.case),
            )
            for p in pairs
        )
        if mode != "running" or prev_mode != "running":
            law.reset()
        forces = [(0.0,) * 5] * 5
        period = 0.02 + 1e-4 * (cycle % 3)
        if mode == "running":
            step = law.step(bodies, pairs, goal, period, {"bx": bx})
            forces = [tuple(float(x) for x in getattr(step, n)) for n in ("u_a", "u_r", "u_s", "u_d", "u")]
        prev_mode = mode
        snaps.append(
            CycleSnapshot(
                t=cycle * 0.02,
                wall_time_ns=1_700_000_000_000_000_000 + cycle * 20_000_000,
                cycle=cycle,
                mode=mode,
                goal=goal,
                bodies=bodies_json,
                min_distance_m=seps[0].distance_m,
                separations=seps,
                u_a=forces[0],
                u_r=forces[1],
                u_s=forces[2],
                u_d=forces[3],
                u=forces[4],
                loop=LoopTiming(period, 1e-3, 0),
                axes={"bx": AxisSample(bx, 0.0)},
            )
        )
    with McapRecorder(path, options=RecorderOptions(image_period_s=None)) as rec:
        for s in snaps:
            if s.cycle not in lose:
                rec.publish(s)
    return snaps


MODES = ["idle"] * 3 + ["running"] * 10 + ["hold"] * 2 + ["running"] * 10


def test_identical_replay(tmp_path):
    path = tmp_path / "r.mcap"
    make_recording(path, MemoryLaw(), MODES)
    law = MemoryLaw()
    report = replay_file(path, Replayer(body_separations, law))
    assert report.ok, [d.line() for d in report.differences]
    assert report.states == len(MODES)
    assert report.checks["control"].compared == 20 * 5  # five forces per running cycle
    assert report.checks["geometry"].compared == len(MODES)
    assert law.resets >= 2


def test_changed_law_is_reported_from_the_first_running_cycle(tmp_path):
    path = tmp_path / "r.mcap"
    make_recording(path, MemoryLaw(), MODES)
    report = replay_file(path, Replayer(body_separations, MemoryLaw(gain=0.31)))
    assert not report.ok
    first = report.differences[0]
    assert (first.cycle, first.check, first.what) == (3, "control", "u_a")
    assert report.checks["control"].differing == 20 * 2  # u_a and u on each running cycle


def test_missing_reset_after_hold_is_found(tmp_path):
    """A law whose memory survives the hold differs exactly after the hold."""
    path = tmp_path / "r.mcap"
    make_recording(path, MemoryLaw(), MODES)

    class NoReset(MemoryLaw):
        def reset(self) -> None:
            self.resets += 1

    report = replay_file(path, Replayer(body_separations, NoReset()))
    cycles = sorted({d.cycle for d in report.differences if d.what == "u_s"})
    assert cycles and cycles[0] == 15  # first running cycle after the hold


def test_missing_states_suspend_the_control_check_until_the_next_reset(tmp_path):
    """States lost on the way to the file break the law's memory: replay says so and compares
    control again from the loop's next reset (here the running cycle after the hold)."""
    path = tmp_path / "r.mcap"
    make_recording(path, MemoryLaw(), MODES, lose=frozenset({6, 7}))
    report = replay_file(path, Replayer(body_separations, MemoryLaw()))
    assert report.ok, [d.line() for d in report.differences]
    # Running cycles 3-5 compared, 8-12 not (memory unknown), 15-24 compared after the reset.
    assert report.checks["control"].compared == (3 + 10) * 5
    assert any("1 gap(s) in the recorded cycles" in n for n in report.notes)


def test_tampered_recording_geometry_and_force(tmp_path):
    path = tmp_path / "r.mcap"
    snaps = make_recording(path, MemoryLaw(), MODES)
    bad = list(snaps)
    s = bad[7]
    sep = replace(s.separations[0], distance_m=s.separations[0].distance_m + 1e-6)
    bad[7] = replace(s, separations=(sep,), u_r=(0.0, 0.0, 1.0, 0.0, 0.0))
    tampered = tmp_path / "t.mcap"
    with McapRecorder(tampered, options=RecorderOptions(image_period_s=None)) as rec:
        for x in bad:
            rec.publish(x)
    report = replay_file(tampered, Replayer(body_separations, MemoryLaw()))
    found = {(d.cycle, d.check, d.what) for d in report.differences}
    assert found == {(7, "geometry", "a-b distance"), (7, "control", "u_r")}
    geometry = next(d for d in report.differences if d.check == "geometry")
    assert geometry.error == pytest.approx(1e-6)


def test_cut_off_recording_replays_up_to_last_flush(tmp_path):
    path = tmp_path / "r.mcap"
    make_recording(path, MemoryLaw(), MODES)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) - 200])  # lose the summary and footer
    report = replay_file(cut, Replayer(body_separations, MemoryLaw()))
    assert report.ok and report.states == len(MODES)
    assert any("torn" in n for n in report.notes)
    assert json.loads(json.dumps(report.to_json_dict()))["ok"] is True


def test_vision_is_re_measured_from_the_frames_each_state_names(tmp_path):
    """A state's recorded frames (matched by the frame ids it names, whether the recorder wrote
    them before or after the state) are measured again and compared with its bodies; an
    estimator that is off by 10 um (or turns an axis) is reported, per body."""
    from daemon.ports import Measurement
    from drivers.image_channel import decode_frame
    from tests.telemetry.fakes import make_frame, make_snapshot

    path = tmp_path / "v.mcap"
    current = {"id": 0}

    def camera():
        return make_frame(current["id"], 30, 40)

    with McapRecorder(path, {"i": camera, "j": camera}, RecorderOptions(image_period_s=1e-6)) as rec:
        for cycle in range(1, 31):
            if cycle % 2:  # frame first, then the state measuring it
                current["id"] = cycle
                time.sleep(0.004)
            rec.publish(replace(make_snapshot(cycle), frames={"i": cycle, "j": cycle}))
            if not cycle % 2:  # state first
                current["id"] = cycle
                time.sleep(0.004)

    class Estimator:
        def __init__(self, offset: float, turn: float = 0.0) -> None:
            self.offset, self.turn = offset, turn
            self.ids: list[int] = []
            self.resets = 0

        def reset(self) -> None:
            self.resets += 1

        def estimate(self, frames):
            assert set(frames) == {"i", "j"} and all(f.image.shape == (30, 40) for f in frames.values())
            assert frames["i"].frame_id == frames["j"].frame_id
            self.ids.append(frames["i"].frame_id)
            shifted = {}
            for name, pose in make_snapshot(0).bodies.items():
                c = body_from_json(name, pose.to_json_dict()).cylinders[0]
                axis = c.axis + [0.0, self.turn, 0.0]
                shifted[name] = type(body_from_json(name, pose.to_json_dict()))(
                    name, (type(c)(c.base + [self.offset, 0, 0], axis, c.length, c.diameter),)
                )
            return Measurement(shifted, 0.0)

    good = Estimator(0.0)
    report = replay_file(path, Replayer(body_separations, None, good, decode_frame))
    # Frames were recorded for most cycles, in both orders; each is measured for its own cycle.
    assert len(good.ids) >= 10 and good.resets == len(good.ids) == report.vision_sets
    assert any(i % 2 for i in good.ids) and any(not i % 2 for i in good.ids)
    for check in ("vision a base", "vision a axis", "vision b base", "vision b axis"):
        assert report.checks[check].compared == len(good.ids) and report.checks[check].differing == 0
    off = Estimator(10e-6, turn=1e-3)
    report = replay_file(path, Replayer(body_separations, None, off, decode_frame, max_differences=1000))
    assert report.checks["vision a base"].differing == len(off.ids)
    assert report.checks["vision b base"].max_error == pytest.approx(10e-6)
    assert report.checks["vision b base"].rms_error == pytest.approx(10e-6)
    assert report.checks["vision b axis"].differing == len(off.ids)
    base = [d for d in report.differences if d.check == "vision a base"]
    assert sorted(d.cycle for d in base) == sorted(off.ids)


def test_states_without_frame_ids_say_vision_was_not_replayed(tmp_path):
    from drivers.image_channel import decode_frame
    from tests.telemetry.fakes import make_frame, make_snapshot

    path = tmp_path / "old.mcap"
    with McapRecorder(path, {"i": lambda: make_frame(1, 8, 8)}, RecorderOptions(image_period_s=1e-6)) as rec:
        rec.publish(make_snapshot(0))
        time.sleep(0.01)

    class Never:
        def estimate(self, frames):
            raise AssertionError("no state names its frames")

    report = replay_file(path, Replayer(body_separations, None, Never(), decode_frame))
    # (make_snapshot's separations are made up: only the vision side is looked at here)
    assert not any(c.startswith("vision") for c in report.checks)
    assert any("name no measured frame ids" in n for n in report.notes)
