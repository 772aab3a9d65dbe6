"""Figures of the camera and CAN drivers: Aravis fake GigE camera throughput, MCAP image
encoding, replay, simulated camera rendering, CiA 402 SDO round trips over virtual CAN.
Reports numbers only (medians of a few repetitions); never fails on timing."""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time

import numpy as np

from drivers.camera import Frame
from tests.bench.record import figure


def _fmt(values: list[float], unit: str = "ms", scale: float = 1e3) -> str:
    values = sorted(values)
    p90 = values[min(len(values) - 1, int(0.9 * len(values)))]
    median = statistics.median(values) * scale
    return f"median {median:.3f} {unit}, p90 {p90 * scale:.3f} {unit} (n={len(values)})"


def bench_image_channel() -> None:
    from drivers.image_channel import decode_frame, encode_frame

    rng = np.random.default_rng(0)
    for shape in ((480, 640), (2050, 2448)):
        frame = Frame(rng.integers(0, 255, shape, dtype=np.uint8), 1, 0, 0.0)
        enc, dec = [], []
        for _ in range(10):
            t = time.perf_counter()
            data = encode_frame(frame, "cam0", 0)
            enc.append(time.perf_counter() - t)
            t = time.perf_counter()
            decode_frame(data)
            dec.append(time.perf_counter() - t)
        size = f"{shape[1]}x{shape[0]}"
        figure(f"image channel {size} mono8, encode (median)", statistics.median(enc) * 1e3, "ms",
               f"{len(data) / 1e6:.2f} MB/message")
        figure(f"image channel {size} mono8, decode (median)", statistics.median(dec) * 1e3, "ms")
        print(f"image channel {shape[1]}x{shape[0]} mono8: {len(data) / 1e6:.2f} MB/message; "
              f"encode {_fmt(enc)}; decode {_fmt(dec)}")


def bench_replay() -> None:
    from mcap.writer import Writer

    from drivers.image_channel import encode_frame, register_image_channel
    from drivers.replay_camera import ReplayCamera

    rng = np.random.default_rng(1)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "rec.mcap")
        with open(path, "wb") as stream:
            writer = Writer(stream)
            writer.start()
            channel = register_image_channel(writer, "cam0")
            for k in range(200):
                f = Frame(rng.integers(0, 255, (480, 640), dtype=np.uint8), k + 1, k * 20_000_000, k * 0.02)
                writer.add_message(channel, k, encode_frame(f, "cam0", k), k)
            writer.finish()
        with ReplayCamera(path, "cam0", speed=None) as cam:
            t = time.perf_counter()
            for _ in range(200):
                cam.grab(5.0)
            dt = time.perf_counter() - t
        figure("replay camera, lock-step 640x480", 200 / dt, "frames/s")
        print(f"replay lock-step 640x480: {200 / dt:.0f} frames/s")


def bench_sim_camera() -> None:
    from daemon.geometry.types import Cylinder
    from daemon.vision.camera_model import orthographic_camera
    from sim_backends.sim_camera import SimCamera
    from sim_backends.world import SimClock

    model = orthographic_camera("cam0", view=(0.0, 1.0, 0.0))
    cyls = [Cylinder((-0.5e-3, 0.0, 0.0), (1.0, 0.0, 0.0), 1e-3, 0.985e-3),
            Cylinder((0.2e-3, 0.0, 0.6e-3), (0.0, 0.0, 1.0), 2e-3, 0.5e-3)]
    for roi in ((904, 785, 640, 480), None):
        cam = SimCamera("cam0", lambda: cyls, model, clock=SimClock(), seed=1)
        cam.set_trigger("software")
        if roi:
            cam.set_roi(*roi)
        times = []
        with cam:
            cam.trigger()
            cam.grab(60.0)  # numba compile
            for _ in range(10):
                t = time.perf_counter()
                cam.trigger()
                cam.grab(10.0)
                times.append(time.perf_counter() - t)
        label = f"{roi[2]}x{roi[3]}" if roi else f"full {model.width}x{model.height}"
        figure(f"sim camera trigger to frame, {label} (median)", statistics.median(times) * 1e3, "ms")
        print(f"sim camera trigger-to-frame {label}: {_fmt(times)}")


def bench_aravis() -> None:
    if shutil.which("arv-fake-gv-camera-0.8") is None:
        print("aravis: arv-fake-gv-camera-0.8 missing, skipped")
        return
    from tests.drivers.test_aravis_camera import FakeCamera, fake_camera_lock

    with fake_camera_lock():  # one fake camera per machine: wait for a test run using it
        fake_camera = FakeCamera(f"BENCH{os.getpid() % 100000}")
        fake_camera.ensure()
        try:
            _bench_aravis(fake_camera)
        finally:
            fake_camera.stop()


def _bench_aravis(fake_camera) -> None:  # type: ignore[no-untyped-def]
    from drivers.aravis_camera import AravisCamera

    serial = fake_camera.serial
    for rate, roi in ((50.0, (0, 0, 640, 480)), (200.0, (0, 0, 640, 480)), (15.0, None)):
        cam = AravisCamera("cam0", address="127.0.0.1", serial=serial)
        if roi:
            cam.set_roi(*roi)
        cam.set_frame_rate(rate)
        with cam:
            cam.grab(5.0)
            n0 = cam.frames_received
            t = time.perf_counter()
            while time.perf_counter() - t < 2.0:
                cam.grab(5.0)
            dt = time.perf_counter() - t
            got = cam.frames_received - n0
            label = f"{roi[2]}x{roi[3]}" if roi else "full 2048x2048"
            figure(f"Aravis fake GigE camera {label} at {rate:g} Hz asked", got / dt, "frames/s",
                   f"{cam.dropped_frames} dropped")
            print(f"aravis fake GigE {label} asked {rate:g} Hz: {got / dt:.1f} frames/s received, "
                  f"{cam.dropped_frames} dropped")
    cam = AravisCamera("cam0", address="127.0.0.1", serial=serial)
    cam.set_roi(0, 0, 64, 64)
    with cam:
        cam.grab(5.0)
        fake_camera.stop()
        t = time.perf_counter()
        while cam.fault is None and time.perf_counter() - t < 60:
            time.sleep(0.05)
        print(f"aravis: killed camera reported as {type(cam.fault).__name__} after "
              f"{time.perf_counter() - t:.1f} s")


def bench_cia402() -> None:
    from drivers.cia402 import Cia402
    from drivers.stage import AxisConfig
    from sim_backends.emulators.cia402_drive import Cia402Drive
    from sim_backends.motion import AxisDynamics, SimAxis

    channel = f"bench-cia402-{os.getpid()}"
    axis = SimAxis("az", AxisDynamics(0.01, 0.5, 1e-7, -0.01, 0.01))
    drive = Cia402Drive(channel, 7, axis, 1e7)
    ctl = Cia402(channel, [AxisConfig("az", 7, 1e7, max_velocity=0.008)], interface="virtual")
    try:
        t = time.perf_counter()
        ctl.configure()
        configure = time.perf_counter() - t
        t = time.perf_counter()
        ctl.activate()
        activate = time.perf_counter() - t
        print(f"cia402 virtual CAN: configure {configure * 1e3:.1f} ms, activate {activate * 1e3:.1f} ms")
        sdo = []
        for _ in range(200):
            t = time.perf_counter()
            ctl._run_on_worker(lambda: ctl.read("az", 0x6041))
            sdo.append(time.perf_counter() - t)
        figure("CiA 402 SDO upload over virtual CAN (median)", statistics.median(sdo) * 1e3, "ms")
        print(f"cia402 SDO upload via the worker: {_fmt(sdo)}")
        ages = []
        for _ in range(100):
            time.sleep(0.005)
            ages.append(time.monotonic() - ctl.state().axes["az"].timestamp)
        print(f"cia402 state() age (1 axis, poll_interval {ctl.poll_interval * 1e3:g} ms): {_fmt(ages)}")
        t = time.perf_counter()
        ctl.move_to({"az": 0.001})
        ctl.wait_until_idle(5.0)
        print(f"cia402 1 mm move to idle: {(time.perf_counter() - t) * 1e3:.0f} ms "
              f"(profile {0.001 / 0.01 + 0.01 / 0.5:.3f} s)")
    finally:
        ctl.close()
        drive.close()


def main() -> None:
    bench_image_channel()
    bench_replay()
    bench_sim_camera()
    bench_cia402()
    bench_aravis()


if __name__ == "__main__":
    main()
