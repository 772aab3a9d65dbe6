"""The frame-health watchdog on its own: values in, verdicts out (no clock, no camera, no loop).
Times are chosen to be exact in binary (a 1/16 s limit), so the edges of the limits are exact."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.runtime.frame_watchdog import MIN_FINGERPRINT_PIXELS, FrameWatchdog, pixel_fingerprint
from daemon.runtime.modes import Hazard
from drivers.camera import Frame

LIMIT = 0.0625  # s
T0 = 100.0  # s, loop clock
NO_PIXELS = np.zeros((1, 1), np.uint8)  # a placeholder image: nothing to fingerprint


def frame(frame_id: int, t: float, image: np.ndarray = NO_PIXELS, device_ns: int | None = None) -> Frame:
    ns = frame_id * 20_000_000 if device_ns is None else device_ns
    return Frame(image, frame_id, ns, t)


def noise(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (48, 64), np.uint8)


def test_a_new_fresh_frame_is_fit() -> None:
    verdict = FrameWatchdog(LIMIT).check("cam0", T0, None, frame(1, T0))
    assert verdict.fit and verdict.hazards == ()
    assert verdict.camera_fault is None and verdict.problem is None


def test_no_frame() -> None:
    verdict = FrameWatchdog(LIMIT).check("cam0", T0, None, None)
    assert not verdict.fit
    assert verdict.hazards == (Hazard("no_frame", "no frame from camera cam0"),)


def test_a_camera_fault_holds_but_its_fresh_frame_is_still_measured() -> None:
    verdict = FrameWatchdog(LIMIT).check("cam1", T0, RuntimeError("link lost"), frame(1, T0))
    assert verdict.fit
    assert verdict.hazards == (Hazard("camera_fault", "camera cam1 fault: link lost"),)


def test_a_fault_comes_before_the_frame_problem() -> None:
    verdict = FrameWatchdog(LIMIT).check("cam1", T0, OSError("gone"), None)
    assert [h.kind for h in verdict.hazards] == ["camera_fault", "no_frame"]
    assert not verdict.fit


def test_a_frame_as_old_as_the_limit_is_fresh_and_older_is_stale() -> None:
    dog = FrameWatchdog(LIMIT)
    assert dog.check("cam0", T0 + LIMIT, None, frame(1, T0)).fit
    verdict = dog.check("cam0", T0 + 2 * LIMIT, None, frame(1, T0))
    assert verdict.problem == Hazard("stale_frame", "stale frame from camera cam0 (125 ms old)")
    assert not verdict.fit and not verdict.problem.latched


def test_a_repeated_frame_is_frozen_only_beyond_the_limit_and_recovers_with_a_new_one() -> None:
    dog = FrameWatchdog(LIMIT)
    assert dog.check("cam0", T0, None, frame(7, T0)).fit
    assert dog.check("cam0", T0 + LIMIT, None, frame(7, T0 + LIMIT)).fit  # fresh host time, same frame
    verdict = dog.check("cam0", T0 + 2 * LIMIT, None, frame(7, T0 + 2 * LIMIT))
    assert verdict.problem == Hazard("frozen_frame", "frozen frame from camera cam0 (frame 7 for 125 ms)")
    assert dog.check("cam0", T0 + 3 * LIMIT, None, frame(8, T0 + 3 * LIMIT)).fit
    # the new frame is timed from its own first sight
    assert dog.check("cam0", T0 + 4 * LIMIT, None, frame(8, T0 + 4 * LIMIT)).fit


def test_a_frame_is_the_same_only_with_the_same_id_and_device_time() -> None:
    dog = FrameWatchdog(LIMIT)
    dog.check("cam0", T0, None, frame(7, T0, device_ns=1))
    assert dog.check("cam0", T0 + 2 * LIMIT, None, frame(7, T0 + 2 * LIMIT, device_ns=2)).fit
    assert dog.check("cam0", T0 + 4 * LIMIT, None, frame(8, T0 + 4 * LIMIT, device_ns=2)).fit


def test_a_repeat_is_timed_from_its_first_sight_across_stale_cycles() -> None:
    dog = FrameWatchdog(LIMIT)
    dog.check("cam0", T0, None, frame(7, T0))
    stale = dog.check("cam0", T0 + 2 * LIMIT, None, frame(7, T0)).problem
    assert stale is not None and stale.kind == "stale_frame"
    verdict = dog.check("cam0", T0 + 3 * LIMIT, None, frame(7, T0 + 3 * LIMIT))
    assert verdict.problem == Hazard("frozen_frame", "frozen frame from camera cam0 (frame 7 for 188 ms)")


def test_identical_pixels_under_new_ids_are_frozen_beyond_the_limit_and_recover() -> None:
    dog = FrameWatchdog(LIMIT)
    stuck = noise(1)
    assert dog.check("cam0", T0, None, frame(1, T0, noise(0))).fit
    assert dog.check("cam0", T0 + LIMIT / 2, None, frame(2, T0 + LIMIT / 2, stuck)).fit
    assert dog.check("cam0", T0 + LIMIT * 1.5, None, frame(3, T0 + LIMIT * 1.5, stuck)).fit  # at the limit
    verdict = dog.check("cam0", T0 + LIMIT * 2, None, frame(4, T0 + LIMIT * 2, stuck.copy()))
    assert verdict.problem == Hazard(
        "frozen_frame", "frozen frame from camera cam0 (identical pixels for 94 ms)"
    )
    assert dog.check("cam0", T0 + LIMIT * 2.5, None, frame(5, T0 + LIMIT * 2.5, noise(2))).fit


def test_each_camera_is_judged_on_its_own() -> None:
    dog = FrameWatchdog(LIMIT)
    same = noise(3)
    for cam in ("cam0", "cam1"):
        assert dog.check(cam, T0, None, frame(1, T0, same)).fit
    assert dog.check("cam1", T0 + 2 * LIMIT, None, frame(2, T0 + 2 * LIMIT, same)).problem is not None
    assert dog.check("cam0", T0 + 2 * LIMIT, None, frame(2, T0 + 2 * LIMIT, noise(4))).fit


def test_frames_without_pixels_are_never_frozen_by_their_pixels() -> None:
    dog = FrameWatchdog(LIMIT)
    for i in range(10):
        assert dog.check("cam0", T0 + i * LIMIT, None, frame(i, T0 + i * LIMIT)).fit


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((0, 0), np.uint8),
        np.zeros((1, MIN_FINGERPRINT_PIXELS - 1), np.uint8),
        np.zeros((16, 16, 3), np.uint8),
        [[0] * 64] * 64,
    ],
    ids=["empty", "too-few-pixels", "three-dimensional", "not-an-array"],
)
def test_no_fingerprint_without_a_grey_image(image: object) -> None:
    assert pixel_fingerprint(image) is None  # type: ignore[arg-type]


def test_the_fingerprint_tells_images_apart() -> None:
    a = noise(5)
    assert pixel_fingerprint(np.zeros((1, MIN_FINGERPRINT_PIXELS), np.uint8)) is not None
    assert pixel_fingerprint(a) == pixel_fingerprint(a.copy())
    assert pixel_fingerprint(a) != pixel_fingerprint(noise(6))
