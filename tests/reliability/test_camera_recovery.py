"""Camera faults on the rendered simulated rig (issue 19 §4, §6; issue 14 §3): a killed render
worker is respawned and the rig runs again after the usual resume; a SIGKILLed `microrig run`
leaves nothing in /dev/shm; Ctrl-C prints no traceback from the workers; one dropped frame in
three does not hold the rig.

The rig here is the default one (`[sim] cameras = "rendered"`, software trigger): frames
rendered in worker processes, daemon.vision on them, the loop in real time in its own thread.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from daemon.cli.sim_rig_assembly import SimRig
from daemon.config import load_config
from daemon.runtime.assemble import build_loop
from daemon.runtime.snapshot import CommandInbox, CycleSnapshot, ModeEvent, Resume, SetGoal
from sim_backends.render_worker import ProcessRenderer
from tests.depth import cases, full
from tests.reliability.load_conditions import frames_late, reused_frames

ROOT = Path(__file__).resolve().parents[2]
GOAL = (1619e-6, 1314e-6, -500e-6)
WAIT = 120.0  # s: generous, an outcome ends every wait as soon as it is seen


class Capture:
    def __init__(self) -> None:
        self.snapshots: list[CycleSnapshot] = []
        self.events: list[ModeEvent] = []

    def offer(self, snapshot: CycleSnapshot) -> None:
        self.snapshots.append(snapshot)

    def event(self, event: ModeEvent) -> None:
        self.events.append(event)


class RenderedRig:
    """The default simulated rig, in process (the fault knobs are Python objects)."""

    def __init__(self) -> None:
        config = load_config()
        assert config.sim is not None and config.sim.cameras == "rendered"
        self.config = config
        self.sim = SimRig(config)
        self.sim.start()
        self.inbox = CommandInbox()
        self.capture = Capture()
        self.loop = build_loop(
            config,
            self.sim.cameras,
            self.sim.vision,
            self.sim.kinematics,
            self.sim.controllers,
            self.inbox,
            self.capture,
            realtime=False,
            frame_trigger=self.sim.frame_trigger,
        )
        self.loop.warm_up()
        self.loop.start()

    def command(self, cmd: object) -> dict:
        return self.inbox.submit(cmd).result(timeout=30)

    def wait(self, what: str, pred: Callable[[CycleSnapshot], bool], timeout: float = WAIT) -> CycleSnapshot:
        end = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < end:
            snaps = self.capture.snapshots
            for snap in snaps[seen:]:
                if pred(snap):
                    return snap
            seen = len(snaps)
            time.sleep(0.02)
        last = self.capture.snapshots[-1] if self.capture.snapshots else None
        events = [f"{e.old_mode}->{e.new_mode}: {e.reason}" for e in self.capture.events[-4:]]
        state = None if last is None else (last.mode, last.faults)
        raise AssertionError(f"timed out waiting for {what}; last: {state}; {events}")

    def start_moving(self) -> CycleSnapshot:
        self.wait("b measured", lambda s: "b" in s.bodies)
        reply = self.command(SetGoal(GOAL))
        assert reply["ok"], reply
        return self.wait("running", lambda s: s.mode == "running")

    def close(self) -> None:
        self.loop.request_stop()
        self.loop.join(30)
        self.sim.close()


@pytest.fixture
def rig():
    r = RenderedRig()
    try:
        yield r
    finally:
        r.close()


def _b_moved(rig: RenderedRig, start: CycleSnapshot, metres: float) -> Callable[[CycleSnapshot], bool]:
    def moved(s: CycleSnapshot) -> bool:
        if s.mode != "running" or "b" not in s.bodies:
            return False
        d = np.subtract(s.bodies["b"].base_m, start.bodies["b"].base_m)
        return float(np.linalg.norm(d)) > metres

    return moved


# ------------------------------------------------------------------ §4: a killed render worker
# The same code for either camera: both at full depth, camera i under ci (each case is a rig of
# its own and a kill-and-respawn in real time).
@pytest.mark.parametrize("name", cases(["i", "j"]))
def test_a_killed_render_worker_is_respawned_and_the_rig_runs_again_after_resume(rig: RenderedRig, name: str):
    """Before: the camera's acquisition thread ended with the worker; the rig held, and every
    resume was refused until a restart."""
    rig.start_moving()
    camera = rig.sim.sensors[name]
    renderer = camera.render
    assert isinstance(renderer, ProcessRenderer)
    old_pid = renderer.pid
    os.kill(old_pid, signal.SIGKILL)
    died = f"render worker (pid {old_pid}) died (killed by SIGKILL)"
    held = rig.wait("a hold naming the dead worker", lambda s: any(died in f for f in s.faults))
    assert held.mode == "hold", (held.mode, held.faults)
    assert all(a.velocity_command == 0.0 for a in held.axes.values())
    assert any(e.new_mode == "hold" and f"camera {name} fault" in e.reason for e in rig.capture.events), [
        e.reason for e in rig.capture.events
    ]
    # The event stream says what the camera does about it (reopening, then recovered).
    rig.wait("the camera reopening", lambda s: any("reopen" in f and f"camera {name}" in f for f in s.faults))
    assert _wait(lambda: camera.fault is None and renderer.spawned == 2), camera.fault
    assert renderer.pid not in (None, old_pid)
    reply = {"ok": False}
    end = time.monotonic() + WAIT
    while time.monotonic() < end:  # the usual resume (a camera fault is not latched: the rig
        reply = rig.command(Resume())  # may have resumed by itself meanwhile, also "ok")
        if reply["ok"]:
            break
        time.sleep(0.1)
    assert reply["ok"] and reply["mode"] == "running", reply
    start = rig.wait("running with b measured", lambda s: s.mode == "running" and "b" in s.bodies)
    rig.wait("b moving again", _b_moved(rig, start, 20e-6))
    assert camera.dropped_frames >= 0 and camera.frames_received > 0


def _wait(condition: Callable[[], bool], timeout: float = WAIT) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.01)
    return bool(condition())


# ------------------------------------------------------------------ §6: dropped frames
def _hold_cycles(snaps: list[CycleSnapshot]) -> list[CycleSnapshot]:
    return [s for s in snaps if s.mode != "running"]


def test_one_dropped_frame_in_three_never_holds_the_rig(rig: RenderedRig):
    """The docs' claim on dropped frames, with its rate: frames lost one at a time (here every
    third one of camera i) never hold a rig whose loop keeps its period.

    A frame lost means the loop measures the pair one period older (the frame pairing falls
    back to the newest slot both cameras have), so its age grows by one period. The test runs
    a baseline without drops, the drops, and a baseline again, in the same run: if the machine
    cannot keep the rig running even without drops (a hold in a baseline), the claim cannot be
    tested here and the test skips, saying so; so it does when the loop overruns more while frames
    are dropped, or when frames are already late without drops (a late frame beside a lost one is
    not "one at a time")."""
    rig.start_moving()
    camera = rig.sim.sensors["i"]
    # Each phase is ~phase_s x 50 cycles. At ci 2.5 s: ~40 frames lost one at a time in the drop
    # phase, each a chance for the hold the claim rules out (4 s, ~65 lost, at full depth).
    phase_s = 4.0 if full() else 2.5

    def run_phase(drop_every: int) -> tuple[list[CycleSnapshot], int]:
        camera.drop_every = drop_every
        overruns, first = rig.loop.stats.overruns, len(rig.capture.snapshots)
        time.sleep(phase_s)
        return rig.capture.snapshots[first:], rig.loop.stats.overruns - overruns

    rig.wait("b moving", lambda s: s.mode == "running" and "b" in s.bodies)
    before, over_before = run_phase(0)
    dropped_at = camera.dropped_frames
    dropping, over_dropping = run_phase(3)
    lost = camera.dropped_frames - dropped_at
    after, over_after = run_phase(0)
    baseline_holds = len(_hold_cycles(before)) + len(_hold_cycles(after))
    if baseline_holds:
        reason = (
            f"machine too busy to test the claim: without drops the rig held {baseline_holds} cycles "
            f"and overran {over_before + over_after} times in {2 * phase_s:g} s"
        )
        print(reason)
        pytest.skip(reason)
    if over_dropping > 1.5 * max(over_before, over_after) + 2:
        # The claim (docs/explanation/modes.md) is about lost frames on a loop that keeps its
        # period: a late cycle on top of a lost frame ages the pair past the limit, which is the
        # machine's load (seen beside two CPU hogs: 24 overruns in 4 s against ~12 per drop-free
        # phase). Overruns at the drop-free phases' rate are this rig's normal and stay tested.
        reason = (
            f"machine too busy to test the claim: the loop overran {over_dropping} times while frames"
            f" were dropped ({over_before + over_after} in the drop-free phases)"
        )
        print(reason)
        pytest.skip(reason)
    if frames_late([*before, *after], "i"):
        reused = reused_frames(before, "i") + reused_frames(after, "i")
        # The claim is about frames lost one at a time: a frame that is late (the camera's
        # renderer starved of CPU) next to a lost one is two missing periods, past the stale
        # limit of three (seen beside two CPU hogs and three other jobs: frames 61-74 ms old).
        reason = (
            f"machine too busy to test the claim: without drops, {reused} of {len(before) + len(after)}"
            f" cycles already measured camera i's previous frame (its next one late)"
        )
        print(reason)
        pytest.skip(reason)
    assert lost >= len(dropping) // 4, (lost, len(dropping))  # the knob did drop frames
    holds = _hold_cycles(dropping)
    why = sorted({f for s in holds for f in s.faults})
    assert not holds, (
        f"{len(holds)} of {len(dropping)} cycles held with 1 frame in 3 lost ({lost} lost, "
        f"{over_dropping} overruns): {why[:4]}"
    )


# ------------------------------------------------------------------ §6: /dev/shm, issue 14 §3
def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out.extend(int(p) for p in text)
    return out


def _workers(pid: int) -> list[int]:
    found = []
    for child in _children(pid):
        try:
            cmd = Path(f"/proc/{child}/cmdline").read_bytes()
        except FileNotFoundError:
            continue
        if b"render_worker" in cmd:
            found.append(child)
    return found


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")


def _start_run(tmp_path: Path, **popen: object) -> tuple[subprocess.Popen, list[int]]:
    env = dict(os.environ, HOME=str(tmp_path))
    daemon = subprocess.Popen(
        [sys.executable, "-m", "daemon", "run", "--no-telemetry", "--duration", "600"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **popen,  # type: ignore[arg-type]
    )
    def up() -> bool:  # both workers have mapped their frame buffer (after their set-up)
        if daemon.poll() is not None:
            return False
        workers = _workers(daemon.pid)
        return len(workers) == 2 and all(
            "/memfd:microrig-render" in Path(f"/proc/{w}/maps").read_text() for w in workers
        )

    ok = _wait(up, 300.0)
    if not ok:
        daemon.kill()
        _, err = daemon.communicate()
        raise AssertionError(f"microrig run did not bring its render workers up: {err[-2000:]}")
    return daemon, _workers(daemon.pid)


@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="no /dev/shm on this machine")
def test_a_sigkilled_run_leaves_nothing_in_dev_shm(tmp_path: Path):
    """Before: each SIGKILL of `microrig run` left 2 x 10 MB (microrig-render-*) in /dev/shm.
    The frame buffers are memfds now: no name anywhere, freed with the last process."""
    before = set(os.listdir("/dev/shm"))
    daemon, workers = _start_run(tmp_path)
    try:
        during = set(os.listdir("/dev/shm")) - before
        for worker in workers:
            maps = Path(f"/proc/{worker}/maps").read_text()
            assert "/dev/shm/" not in maps, maps
        daemon.send_signal(signal.SIGKILL)  # no cleanup code runs
        daemon.communicate()
        assert _wait(lambda: all(_gone(w) for w in workers), 60.0), "render workers outlived the daemon"
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.communicate()
    after = set(os.listdir("/dev/shm")) - before
    ours = {n for n in during | after if "microrig" in n or (Path("/dev/shm", n).exists()
            and Path("/dev/shm", n).stat().st_size == ProcessRenderer.BUFFER_BYTES)}
    assert not ours, sorted(ours)


def test_ctrl_c_on_run_prints_no_traceback_from_the_render_workers(tmp_path: Path):
    """Issue 14 §3: Ctrl-C at a terminal sends SIGINT to the whole foreground process group;
    the workers ignore it (the daemon shuts them down), so nothing prints a traceback."""
    daemon, workers = _start_run(tmp_path, start_new_session=True)
    try:
        os.killpg(daemon.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
        out, err = daemon.communicate(timeout=120)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.communicate()
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    assert _wait(lambda: all(_gone(w) for w in workers), 60.0)
