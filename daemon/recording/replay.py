"""Replay: re-run the daemon's computations on a recording and report where they differ from
what was recorded.

For every recorded state (``/microrig/state``), in order:

* geometry: ``body_separations`` of the recorded bodies against the recorded separations
  (distance, penetration, case label);
* control: while the recorded mode is ``running`` with a goal, the control law is stepped with
  the recorded bodies, separations, goal, measured period and axis positions, and its forces
  ``u_a, u_r, u_s, u_d, u`` are compared with the recorded ones. The law is reset wherever the
  loop resets it (mode left running, new goal), so its memory (rate filter, stuck hysteresis)
  follows the recording;
* vision: with an estimator, a state whose ``frames`` (camera -> frame id vision measured that
  cycle) were all recorded (frames are throttled, so only some states have them) is measured
  again from exactly those frames, and each body's end-disk centre (m) and axis (rad) are
  compared with the recorded ones. Frames and states are matched by frame id, in whichever
  order the recorder wrote them. The recording holds only every n-th frame while the daemon's
  trackers refined each frame from the previous one, so the trackers are reset before each
  frame set (a fresh coarse search and two-pass refinement, as after a rejection).

Tolerances are absolute (m for distances and positions, rad for axes, m/s or rad/s for forces).
Vision's depend on how the frames were stored: ``raw`` and ``png`` frames are the loop's pixels, so
``pose_m`` / ``axis_rad`` (1 um, 0.01 deg) hold; a set with a ``jpeg`` frame is checked against
``jpeg_pose_m`` / ``jpeg_axis_rad`` (1.5 um, 0.05 deg; measured: at most 0.28 um and 0.014 deg).
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from daemon.geometry.types import Body, Cylinder
from daemon.ports import ControlLaw, Goal, PoseEstimator, SeparationsFn
from daemon.recording.reader import Message, ScanResult, iter_messages
from daemon.recording.recorder import STATE_TOPIC
from drivers.camera import Frame
from drivers.compressed_image import COMPRESSED_SCHEMA_NAME, decode_compressed

if TYPE_CHECKING:  # types only: the geometry's separations import its compiled kernel
    from daemon.geometry.bodies import BodyPairSeparation

FORCES = ("u_a", "u_r", "u_s", "u_d", "u")
MAX_FRAMES = 64  # recorded frames kept for matching (the recorder writes a frame near its cycle)
MAX_WAITING = 500  # states waiting for their frames (most never get any: frames are throttled)
# Vision re-measured from JPEG frames: on a 60 s simulated run at quality 75, 207 frame sets
# differed from the loop's by at most 0.28 um (base) and 0.011 deg (axis); a 5 s run on a busy
# machine, 0.014 deg. The limits leave ~4x.
JPEG_POSE_M = 1.5e-6
JPEG_AXIS_RAD = math.radians(0.05)


@dataclass(frozen=True)
class Tolerances:
    """``pose_m`` / ``axis_rad`` hold for frames stored exactly (``raw`` RawImage or lossless
    ``png``: the same pixels as the loop measured); ``jpeg_pose_m`` / ``jpeg_axis_rad`` for a frame
    set with a JPEG frame (lossy: its edges move by a fraction of a pixel)."""

    distance_m: float = 1e-9
    force: float = 1e-12
    pose_m: float = 1e-6
    axis_rad: float = math.radians(0.01)
    jpeg_pose_m: float = JPEG_POSE_M
    jpeg_axis_rad: float = JPEG_AXIS_RAD


@dataclass(frozen=True)
class Difference:
    cycle: int
    t: float
    check: str  # "geometry", "control", "vision"
    what: str
    recorded: object
    replayed: object
    error: float

    def line(self) -> str:
        return (
            f"cycle {self.cycle} (t={self.t:.3f} s) {self.check}: {self.what}: recorded {self.recorded}, "
            f"replayed {self.replayed} (|diff| {self.error:.3g})"
        )


@dataclass
class CheckStats:
    compared: int = 0
    differing: int = 0
    max_error: float = 0.0
    rms_error: float = 0.0  # over the compared values (inf when one of them is)
    _sum_sq: float = field(default=0.0, repr=False)

    def add(self, error: float, limit: float) -> bool:
        self.compared += 1
        self.max_error = max(self.max_error, error)
        self._sum_sq += error * error
        self.rms_error = math.sqrt(self._sum_sq / self.compared)
        if error > limit:
            self.differing += 1
            return True
        return False


@dataclass
class ReplayReport:
    states: int = 0
    scan: ScanResult = field(default_factory=ScanResult)
    checks: dict[str, CheckStats] = field(default_factory=dict)
    differences: list[Difference] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    vision_sets: int = 0  # recorded frame sets measured again

    @property
    def ok(self) -> bool:
        return not any(s.differing for s in self.checks.values())

    def stats(self, check: str) -> CheckStats:
        return self.checks.setdefault(check, CheckStats())

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "states": self.states,
            "torn": self.scan.torn,
            "checks": {
                k: {n: x for n, x in vars(v).items() if not n.startswith("_")} for k, v in self.checks.items()
            },
            "vision_sets": self.vision_sets,
            "differences": [vars(d) for d in self.differences],
            "notes": self.notes,
        }


def body_from_json(name: str, pose: Mapping[str, Any]) -> Body:
    """A recorded ``BodyPose`` JSON back into a :class:`Body` (``length_m: null`` = semi-infinite)."""
    cylinders = tuple(
        Cylinder(
            np.asarray(c["base_m"], float),
            np.asarray(c["axis"], float),
            math.inf if c["length_m"] is None else float(c["length_m"]),
            float(c["diameter_m"]),
        )
        for c in pose["cylinders"]
    )
    return Body(name, cylinders)


def goal_from_json(goal: Mapping[str, Any] | None) -> Goal | None:
    if goal is None:
        return None
    posture = goal.get("posture_rad")
    return Goal(tuple(goal["position_m"]), None if posture is None else tuple(posture))


class Replayer:
    """Runs the checks on a stream of recorded messages.

    Args:
        separations: :func:`daemon.geometry.body_separations`.
        control: the control law (:class:`daemon.ports.ControlLaw`), or ``None`` to skip.
        estimator: the vision (:class:`daemon.ports.PoseEstimator`), or ``None`` to skip; it is
            reset before each set of frames (the recording holds only some frames: no track carries on).
        decode_frame: image message bytes -> frame (``drivers.image_channel.decode_frame``).
        max_differences: how many differences to keep for the report (all are counted).
    """

    def __init__(
        self,
        separations: SeparationsFn,
        control: ControlLaw | None = None,
        estimator: PoseEstimator | None = None,
        decode_frame: Callable[[bytes], Frame] | None = None,
        tolerances: Tolerances | None = None,
        max_differences: int = 20,
    ) -> None:
        self.separations = separations
        self.control = control
        self.estimator = estimator
        self.decode_frame = decode_frame
        self.tol = tolerances or Tolerances()
        self.max_differences = max_differences
        self.report = ReplayReport()
        self._prev_mode: str | None = None
        self._goal: Goal | None = None
        self._prev_cycle: int | None = None
        self._control_lost = False  # a state is missing: the law's memory cannot be followed
        self._gaps = 0
        # Recorded frames by (camera, frame id), newest last, and states waiting for theirs.
        self._frames: OrderedDict[tuple[str, int], Frame] = OrderedDict()
        self._waiting: deque[tuple[Mapping[str, Any], dict[str, Body]]] = deque(maxlen=MAX_WAITING)
        self._used: set[tuple[str, int]] = set()
        self._lossy: set[tuple[str, int]] = set()  # frames stored as JPEG
        self._recorded_frames = 0
        self._states_with_frames = 0

    def run(self, messages: Iterable[Message]) -> ReplayReport:
        for message in messages:
            if message.topic == STATE_TOPIC:
                self._state(message.json())
            elif message.topic.startswith("/camera/") and self.estimator is not None:
                self._frame(message)
        if self.estimator is not None:
            self._vision_notes()
        if self._gaps:
            self.report.notes.append(
                f"control: {self._gaps} gap(s) in the recorded cycles; control not compared from each "
                "gap to the loop's next reset of the law (its memory cannot be followed)"
            )
        return self.report

    def _vision_notes(self) -> None:
        if self._recorded_frames == 0:
            self.report.notes.append("vision: not replayed (the recording holds no camera frames)")
        elif self._states_with_frames == 0:
            self.report.notes.append(
                "vision: not replayed (the states name no measured frame ids: recorded before "
                "snapshots carried them, or vision never ran)"
            )
        elif self.report.vision_sets == 0:
            self.report.notes.append(
                f"vision: none of the {self._recorded_frames} recorded frames is one a state measured"
            )
        else:
            self.report.notes.append(
                f"vision: {self.report.vision_sets} states re-measured from their recorded frames "
                f"({self._recorded_frames - len(self._used)} of {self._recorded_frames} recorded frames "
                "matched no state)"
            )

    def _differ(
        self,
        check: str,
        state: Mapping[str, Any],
        what: str,
        recorded: object,
        replayed: object,
        error: float,
        limit: float,
    ) -> None:
        if self.report.stats(check).add(error, limit) and len(self.report.differences) < self.max_differences:
            self.report.differences.append(
                Difference(state["cycle"], state["t"], check, what, recorded, replayed, error)
            )

    def _state(self, state: Mapping[str, Any]) -> None:
        self.report.states += 1
        bodies = {name: body_from_json(name, pose) for name, pose in state["bodies"].items()}
        pairs = self.separations(list(bodies.values())) if len(bodies) >= 2 else ()
        self._check_geometry(state, pairs)
        if self.control is not None:
            self._check_control(self.control, state, bodies, pairs)
        if self.estimator is not None and state.get("frames"):
            self._states_with_frames += 1
            self._waiting.append((state, bodies))
            self._match()

    def _check_geometry(self, state: Mapping[str, Any], pairs: Sequence[BodyPairSeparation]) -> None:
        recorded = {(s["a"], s["b"]): s for s in state["separations"]}
        replayed = {(p.body_a, p.body_b): p.separation for p in pairs}
        if set(recorded) != set(replayed):
            self._differ("geometry", state, "body pairs", sorted(recorded), sorted(replayed), math.inf, 0.0)
            return
        for key, rec in recorded.items():
            sep = replayed[key]
            err = max(
                _abs_diff(rec["distance_m"], sep.distance), _abs_diff(rec["penetration_m"], sep.penetration)
            )
            self._differ(
                "geometry",
                state,
                f"{key[0]}-{key[1]} distance",
                rec["distance_m"],
                float(sep.distance),
                err,
                self.tol.distance_m,
            )
            if rec["case"] != str(sep.case):
                self._differ(
                    "geometry", state, f"{key[0]}-{key[1]} case", rec["case"], str(sep.case), math.inf, 0.0
                )

    def _check_control(
        self,
        control: ControlLaw,
        state: Mapping[str, Any],
        bodies: Mapping[str, Body],
        pairs: Sequence[BodyPairSeparation],
    ) -> None:
        mode = state["mode"]
        goal = goal_from_json(state["goal"])
        cycle = int(state["cycle"])
        if self._prev_cycle is not None and cycle != self._prev_cycle + 1:
            # States are missing (dropped by an overloaded sink, or the file was cut): the law's
            # memory (rate filter, stuck hysteresis) is unknown until the loop next resets it.
            self._gaps += 1
            self._control_lost = True
        self._prev_cycle = cycle
        if goal != self._goal:
            self._goal = goal  # a new object only when the goal changes (the law caches by identity)
            control.reset()
            self._control_lost = False
        elif self._prev_mode != "running":
            control.reset()
            self._control_lost = False
        self._prev_mode = mode
        if mode != "running" or self._goal is None or self._control_lost:
            return
        positions = {
            name: a["position"] for name, a in state.get("axes", {}).items() if a["position"] is not None
        }
        try:
            step = control.step(bodies, pairs, self._goal, state["loop"]["period_s"], positions)
        except Exception as err:
            self._differ("control", state, "step", "forces", f"{type(err).__name__}: {err}", math.inf, 0.0)
            return
        replayed = {"u_a": step.u_a, "u_r": step.u_r, "u_s": step.u_s, "u_d": step.u_d, "u": step.u}
        for name in FORCES:
            rec = np.asarray(state["forces"][name], float)
            rep = np.asarray(replayed[name], float)
            n = max(len(rec), len(rep))
            rec, rep = np.pad(rec, (0, n - len(rec))), np.pad(rep, (0, n - len(rep)))
            error = float(np.max(np.abs(rec - rep))) if n else 0.0
            self._differ("control", state, name, _fmt(rec), _fmt(rep), error, self.tol.force)

    def _frame(self, message: Message) -> None:
        if self.decode_frame is None:
            return
        camera = message.topic.split("/")[2]
        lossy = False
        if message.schema_name == COMPRESSED_SCHEMA_NAME:  # PNG / JPEG (the default recordings)
            frame = decode_compressed(message.data)
            lossy = b'"format":"jpeg"' in message.data
        else:
            frame = self.decode_frame(message.data)
        self._recorded_frames += 1
        key = (camera, int(frame.frame_id))
        (self._lossy.add if lossy else self._lossy.discard)(key)
        self._frames[key] = frame
        self._frames.move_to_end(key)  # a looped camera may repeat ids: the newest wins
        while len(self._frames) > MAX_FRAMES:
            self._lossy.discard(self._frames.popitem(last=False)[0])
        self._match()

    def _match(self) -> None:
        """Check every waiting state whose frames have all been read."""
        still: list[tuple[Mapping[str, Any], dict[str, Body]]] = []
        for state, bodies in self._waiting:
            keys = [(camera, int(fid)) for camera, fid in state["frames"].items()]
            if all(k in self._frames for k in keys):
                self._used.update(keys)
                lossy = any(k in self._lossy for k in keys)
                self._check_vision(state, bodies, {k[0]: self._frames[k] for k in keys}, lossy)
            else:
                still.append((state, bodies))
        self._waiting.clear()
        self._waiting.extend(still)

    def _check_vision(
        self,
        state: Mapping[str, Any],
        bodies: Mapping[str, Body],
        frames: Mapping[str, Frame],
        lossy: bool = False,
    ) -> None:
        self.report.vision_sets += 1
        pose_tol = self.tol.jpeg_pose_m if lossy else self.tol.pose_m
        axis_tol = self.tol.jpeg_axis_rad if lossy else self.tol.axis_rad
        assert self.estimator is not None  # only called with one
        self.estimator.reset()
        try:
            measured = self.estimator.estimate(frames).bodies
        except Exception as err:
            self._differ("vision", state, "estimate", "bodies", f"{type(err).__name__}: {err}", math.inf, 0.0)
            return
        for name in sorted(set(measured) - set(bodies)):
            self._differ("vision", state, f"body {name}", "not measured", "measured", math.inf, 0.0)
        for name, body in bodies.items():
            if name not in measured:
                self._differ("vision", state, f"body {name}", "measured", "not measured", math.inf, 0.0)
                continue
            rec, rep = body.cylinders[0], measured[name].cylinders[0]
            error = float(np.linalg.norm(rep.base - rec.base))
            self._differ(
                f"vision {name} base",
                state,
                f"body {name} base (m)",
                _fmt(rec.base),
                _fmt(rep.base),
                error,
                pose_tol,
            )
            turn = math.acos(max(-1.0, min(1.0, float(rep.axis @ rec.axis))))
            self._differ(
                f"vision {name} axis",
                state,
                f"body {name} axis (rad)",
                _fmt(rec.axis),
                _fmt(rep.axis),
                turn,
                axis_tol,
            )


def replay_file(path: Path, replayer: Replayer) -> ReplayReport:
    scan = replayer.report.scan
    topics = None if replayer.estimator is not None else {STATE_TOPIC}
    report = replayer.run(iter_messages(path, topics, scan))
    if scan.torn:
        report.notes.append(f"{path} ends in a torn record ({scan.error}): replayed up to its last flush")
    if report.states == 0:
        report.notes.append(f"{path} has no {STATE_TOPIC} messages")
    return report


def _abs_diff(a: float | None, b: float) -> float:
    if a is not None and float(a) == float(b):  # also inf == inf (parallel semi-infinite overlap)
        return 0.0
    if a is None:
        return 0.0 if not math.isfinite(b) else math.inf
    if not math.isfinite(b):
        return math.inf
    return abs(float(a) - float(b))


def _fmt(v: npt.ArrayLike) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in np.asarray(v, float).ravel()) + "]"
