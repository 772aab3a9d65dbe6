"""Vision figures: renderer ms/frame (640x480 ROI and full frame), extraction ms per cycle
(2 cylinders x 2 views, tracking in ROIs), the daemon's ``VisionPoseEstimator.estimate`` on the
rendered rig's binned frames, per-view and 3-D accuracy on seeded scenes with noise, defocus,
vignetting and clutter, and the stage-grid Jacobian on rendered frames."""

from __future__ import annotations

import math
import time

import numpy as np

from calibration.fit import fit_jacobian
from daemon.cli.sim_rig_assembly import SimRig
from daemon.config import load_config
from daemon.geometry.types import Cylinder
from daemon.vision.estimator import BodySpec, VisionPoseEstimator
from daemon.vision.reconstruct import triangulate
from daemon.vision.tracker import StereoTracker
from drivers.camera import Frame
from sim_backends.render import RenderParams, render
from tests.bench.record import figure
from tests.vision.scenes import HARD, D, angle_between, perturbed_cameras, random_scene, render_views

UP, DOWN = -math.pi / 2, math.pi / 2


def _ms(fn, n: int) -> tuple[float, float]:
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    return float(np.median(ts)), float(np.percentile(ts, 90))


def bench_render() -> None:
    rng = np.random.default_rng(1)
    cams = perturbed_cameras(rng)
    scene = random_scene(rng, cams=cams)
    cam = cams[0]
    e = cam.project(scene.b.base)
    roi = (int(e[0]) - 320, int(e[1]) - 240, 640, 480)
    render(scene.objects, cam, roi, rng, HARD)  # compile / warm
    render(scene.objects, cam, None, rng, HARD)
    for label, r in (("640x480 ROI (both ends, jaws)", roi), ("full frame 2448x2050", None)):
        med, p90 = _ms(lambda r=r: render(scene.objects, cam, r, rng, HARD), 30)
        figure(f"render {label}, median", med, "ms", f"p90 {p90:.2f} ms")
        print(f"render {label}: {med:.2f} ms median, {p90:.2f} ms p90")


def bench_extraction_and_accuracy(n_scenes: int = 20) -> None:
    rng = np.random.default_rng(20261213)
    cams = perturbed_cameras(rng)
    cycle, pos, ang, lat, along, dang = [], [], [], [], [], []
    for _ in range(n_scenes):
        scene = random_scene(rng, cams=cams)
        trackers = [StereoTracker(n, cams, D, expected_angles=[d, d]) for n, d in (("a", DOWN), ("b", UP))]
        # Tracking ROIs of 768x1024 around the gap: both parts with ~3.5 half-widths of body
        # each (what the side calipers read).
        mid = 0.5 * (scene.a.base + scene.b.base)
        imgs, offs = [], []
        for cam in cams:
            e = cam.project(mid)
            x0, y0 = int(e[0]) - 384, int(e[1]) - 512
            imgs.append(render(scene.objects, cam, (x0, y0, 768, 1024), rng, HARD))
            offs.append((x0, y0))
        full = render_views(scene, cams, rng)
        for tr in trackers:
            tr.update(full)  # acquire (coarse search) on full frames
        for _ in range(5):
            t = time.perf_counter()
            poses = [tr.update(imgs, offs) for tr in trackers]
            cycle.append((time.perf_counter() - t) * 1e3)
        for tr, cyl, pose in zip(trackers, (scene.a, scene.b), poses, strict=True):
            pos.append(float(np.linalg.norm(pose.end - cyl.base)))
            ang.append(math.degrees(angle_between(pose.axis, cyl.axis)))
            for cam, o in zip(cams, tr.last_observations, strict=True):
                u = cam.project_direction(cyl.axis)
                u /= np.linalg.norm(u)
                d = o.end_px - cam.project(cyl.base)
                lat.append(d @ [-u[1], u[0]])
                along.append(d @ u)
                dang.append(
                    math.degrees((o.angle - math.atan2(u[1], u[0]) + math.pi) % (2 * math.pi) - math.pi)
                )

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v))))

    figure("extraction per cycle, 2 cylinders x 2 views, 768x1024 ROIs, median",
           float(np.median(cycle)), "ms", f"p90 {np.percentile(cycle, 90):.2f} ms, tracking")
    figure(f"3-D end error, {n_scenes} seeded scenes (rms)", rms(pos) * 1e6, "µm",
           f"max {max(pos) * 1e6:.3f} µm; noise, defocus, vignetting, clutter")
    figure(f"3-D axis error, {n_scenes} seeded scenes (rms)", rms(ang), "°", f"max {max(ang):.5f}°")
    print(
        f"extraction per cycle (2 cylinders x 2 views, tracking, 768x1024 ROIs): {np.median(cycle):.2f} ms "
        f"median, {np.percentile(cycle, 90):.2f} ms p90, best {min(cycle):.2f} ms"
    )
    print(
        f"per view ({len(lat)}): lateral {rms(lat):.4f} px rms (max {np.max(np.abs(lat)):.4f}), along-axis "
        f"{rms(along):.4f} px rms (mean {np.mean(along):+.4f}), angle {rms(dang):.5f} deg rms "
        f"(max {np.max(np.abs(dang)):.5f})"
    )
    print(
        f"3-D ({len(pos)} cylinders): end {rms(pos) * 1e6:.3f} um rms (max {max(pos) * 1e6:.3f}), axis "
        f"{rms(ang):.5f} deg rms (max {max(ang):.5f})"
    )


def bench_estimate_rendered_rig(n: int = 400) -> None:
    """``VisionPoseEstimator.estimate`` on the default rig's frames (its ROIs and 2x2 binning,
    both parts at their start poses, two views), tracking: what the 50 Hz loop pays per cycle
    for vision. The frames are rendered here at full resolution and averaged 2x2 (as the
    camera bins), not by the rig's render workers, so the figure is the estimator's alone."""
    config = load_config(None)
    rig = SimRig(config, with_cameras=False)
    a, b = rig.true_poses()
    cylinders = [*a.cylinders, *b.cylinders]
    rng = np.random.default_rng(3)
    frames = {}
    for name, model in rig.camera_models.items():
        cam = config.cameras[name]
        x0, y0, w, h = cam.roi or (0, 0, model.width, model.height)
        bh, bv = cam.binning
        focus = float(model.depth(a.cylinders[0].base))
        image = render(cylinders, model, (x0, y0, w, h), rng, RenderParams(focus_depth=focus))
        binned = image.astype(float).reshape(h // bv, bv, w // bh, bh).mean(axis=(1, 3))
        frames[name] = Frame(np.rint(binned).astype(np.uint8), 1, 0, 0.0, (x0, y0), binning=(bh, bv))
    bodies = [
        BodySpec(s.name, s.diameter_m, s.length_m, axis_up=s.arm == "upper") for s in config.bodies.values()
    ]
    t = time.perf_counter()
    estimator = VisionPoseEstimator(list(rig.camera_models.values()), bodies)
    build_s = time.perf_counter() - t
    first = estimator.estimate(frames)  # acquisition: coarse search
    assert first.rejected == (), first.rejected
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        estimator.estimate(frames)
        ts.append((time.perf_counter() - t) * 1e3)
    shape = next(iter(frames.values())).image.shape
    figure(f"`VisionPoseEstimator.estimate`, 2 parts x 2 views, {shape[1]}x{shape[0]} binned, median",
           float(np.median(ts)), "ms", f"p90 {np.percentile(ts, 90):.3f} ms, {n} calls, tracking")
    print(
        f"estimate on the rig's frames ({shape[1]}x{shape[0]} binned, 2 parts x 2 views, tracking): "
        f"{np.median(ts):.3f} ms median, {np.percentile(ts, 90):.3f} ms p90, best {min(ts):.3f} ms "
        f"(estimator built, kernels compiled or loaded from numba's cache, in {build_s:.2f} s)"
    )


def bench_heavy_blur(n_scenes: int = 10) -> None:
    """Strong blur (4 px sigma in focus, NA 0.05 defocus) and ~7 DN noise, full frames."""
    prm = RenderParams(blur_sigma=4.0, read_noise=6.5, defocus_sigma_per_m=7e3)
    rng = np.random.default_rng(3)
    cams = perturbed_cameras(rng)
    pos, ang = [], []
    for _ in range(n_scenes):
        scene = random_scene(rng, cams=cams, clearance_range=(20.0, 80.0))
        imgs = render_views(scene, cams, rng, prm)
        for cyl, d in ((scene.a, DOWN), (scene.b, UP)):
            pose = StereoTracker("x", cams, D, expected_angles=[d, d]).update(imgs)
            pos.append(float(np.linalg.norm(pose.end - cyl.base)))
            ang.append(math.degrees(angle_between(pose.axis, cyl.axis)))
    p_rms = float(np.sqrt(np.mean(np.square(pos))))
    a_rms = float(np.sqrt(np.mean(np.square(ang))))
    figure("3-D end error under heavy blur and noise (rms)", p_rms * 1e6, "µm",
           f"max {max(pos) * 1e6:.3f} µm")
    print(
        f"heavy blur + noise, 3-D ({len(pos)} cylinders): end {p_rms * 1e6:.3f} um rms "
        f"(max {max(pos) * 1e6:.3f}), axis {a_rms:.4f} deg rms (max {max(ang):.4f})"
    )


def bench_calibration_grid() -> None:
    """The Jacobian from a rendered 5x5x5 grid (+-100 um) against the true cameras."""
    rng = np.random.default_rng(9)
    cams = perturbed_cameras(rng)
    a = Cylinder((0.0, 0.0, -0.4e-3), (0.0, 0.0, -1.0), math.inf, D)
    g = np.linspace(-100e-6, 100e-6, 5)
    Q = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    trackers = StereoTracker("b", cams, D, expected_angles=[UP, UP])
    E = {c.name: [] for c in cams}
    t0 = time.perf_counter()
    for q in Q:
        b = Cylinder(q, (0.0, 0.0, 1.0), math.inf, D)
        imgs = [render([a, b], cam, None, rng, RenderParams()) for cam in cams]
        trackers.reset()
        trackers.update(imgs)
        for cam, o in zip(cams, trackers.last_observations, strict=True):
            E[cam.name].append(o.end_px)
    elapsed = time.perf_counter() - t0
    fits = {c.name: fit_jacobian(Q, np.array(E[c.name])) for c in cams}
    for c in cams:
        f = fits[c.name]
        print(
            f"calibration grid camera {c.name}: residual {f.residual_rms_px:.4f} px rms, |dJ|/|J| "
            f"{np.linalg.norm(f.J - c.J) / np.linalg.norm(c.J):.2e}"
        )
    models = [c.with_params(fits[c.name].J, fits[c.name].c) for c in cams]
    held = rng.uniform(-100e-6, 100e-6, (30, 3))
    errs = []
    for q in held:
        b = Cylinder(q, (0.0, 0.0, 1.0), math.inf, D)
        imgs = [render([a, b], cam, None, rng) for cam in cams]
        trackers.reset()
        trackers.update(imgs)
        X, _ = triangulate(models, [o.end_px for o in trackers.last_observations])
        errs.append(float(np.linalg.norm(X - q)))
    held_rms = float(np.sqrt(np.mean(np.square(errs))))
    figure("calibrated Jacobian, 30 held-out positions (rms)", held_rms * 1e6, "µm",
           f"max {max(errs) * 1e6:.3f} µm; 5x5x5 rendered grid")
    print(
        f"calibration grid: 125 positions rendered and tracked in {elapsed:.1f} s; held-out 30 positions "
        f"{np.sqrt(np.mean(np.square(errs))) * 1e6:.3f} um rms, {max(errs) * 1e6:.3f} um max"
    )


def main() -> None:
    bench_render()
    bench_extraction_and_accuracy()
    bench_estimate_rendered_rig()
    bench_heavy_blur()
    bench_calibration_grid()


if __name__ == "__main__":
    main()
