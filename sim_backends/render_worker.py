"""Rendering in a worker process: a simulated camera is another device, so its pixels are made
on another core and the daemon's process only receives them (as from a GigE camera).

:class:`ProcessRenderer` is a :class:`sim_backends.sim_camera.RenderFn`: each call sends the
cylinders (stage frame, m), the camera model and the ROI to its own child interpreter
(``python -m sim_backends.render_worker``, small pickles over its stdin/stdout), which runs
:func:`sim_backends.render.render` with fixed :class:`RenderParams` and its own seeded noise,
writes the pixels into a shared-memory frame buffer and answers with their shape and dtype;
the calling acquisition thread (blocked on the pipe, GIL released) copies them out. Pixels do
not go through the pipe: 470 kB in 64 kB pipe chunks cost a context switch per chunk, which on
a loaded machine added tens of milliseconds to a 5 ms render.

Binning is rendered natively (``renders_binned``): a square ``b x b`` binning renders the
binned camera model (:func:`daemon.vision.binning.binned_camera`) with the PSF, defocus blur
and noise scaled to binned pixels (blur / b; a mean of b^2 pixels has b^2 times the
electrons and 1/b the read noise), so a 2x2-binned frame costs a quarter of a full one.
"""

from __future__ import annotations

import mmap
import os
import pickle
import subprocess
import sys
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import replace
from typing import BinaryIO

import numpy as np

from daemon.geometry.types import Cylinder
from daemon.vision.binning import binned_camera
from daemon.vision.camera_model import CameraModel
from drivers.frame_pool import FramePool
from sim_backends.render import RenderParams


def binned_params(params: RenderParams, b: int) -> RenderParams:
    """Optics and sensor of the ``b x b``-binned camera, in binned pixels."""
    if b == 1:
        return params
    return replace(
        params,
        blur_sigma=params.blur_sigma / b,
        defocus_sigma_per_m=params.defocus_sigma_per_m / b,
        electrons_per_dn=params.electrons_per_dn * b * b,
        read_noise=params.read_noise / b,
    )


#: SCHED_FIFO priority of the render workers where permitted: below the loop's (40), above
#: everything at normal priority. A simulated camera is a device: its frame timing must not
#: depend on what else the host runs, as a real camera's does not (it has its own hardware).
WORKER_PRIORITY = 30


def _realtime() -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(WORKER_PRIORITY))
    except (AttributeError, OSError):  # not permitted (no CAP_SYS_NICE) or not Linux
        pass


def _serve(inp: BinaryIO, out: BinaryIO) -> None:
    """The child's loop: (params, seed) once, then requests until EOF or None."""
    from sim_backends.render import render

    _realtime()
    params, seed, buffer_path = pickle.load(inp)
    with open(buffer_path, "r+b") as f:
        buffer = mmap.mmap(f.fileno(), 0)
    rng = np.random.default_rng(seed)
    while True:
        try:
            request = pickle.load(inp)
        except EOFError:
            return
        if request is None:
            return
        cyl_arrays, (J, c, w, h), roi, b = request
        try:
            cylinders = [Cylinder(*values) for values in cyl_arrays]
            model = CameraModel("render", J, c, w, h)
            if b != 1:
                model = binned_camera(model, (b, b))
                roi = (roi[0] // b, roi[1] // b, roi[2] // b, roi[3] // b)
            image = render(cylinders, model, roi, rng, binned_params(params, b))
            if image.nbytes > len(buffer):
                raise ValueError(f"{image.nbytes} B frame > {len(buffer)} B frame buffer")
            np.ndarray(image.shape, image.dtype, buffer=buffer)[...] = image
            reply: object = (image.shape, image.dtype.str)
        except Exception as err:  # noqa: BLE001 - reported to the camera, which faults
            reply = RuntimeError(f"render worker: {err!r}")
        pickle.dump(reply, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()


class ProcessRenderer:
    """A render function backed by one child process (started on first use; :meth:`close`)."""

    renders_binned = True

    #: The frame buffer holds a full 2448x2050 16-bit frame (the larger sensor).
    BUFFER_BYTES = 2448 * 2050 * 2

    def __init__(self, params: RenderParams | None = None, seed: int = 0) -> None:
        self.params = params or RenderParams()
        self.seed = seed
        self._lock = threading.Lock()
        self._process: subprocess.Popen[bytes] | None = None
        self._buffer: mmap.mmap | None = None
        self._buffer_path: str | None = None
        self._pool = FramePool()  # frames out of the shared buffer, reused once released

    def start(self) -> None:
        with self._lock:
            if self._process is not None:
                return
            # A plain child interpreter (not multiprocessing): no fork of a threaded daemon and
            # no re-import of the caller's __main__.
            # The frame buffer: a file in RAM (/dev/shm where there is one) mapped by both.
            shm_dir = "/dev/shm" if os.path.isdir("/dev/shm") else None
            fd, self._buffer_path = tempfile.mkstemp(prefix="microrig-render-", dir=shm_dir)
            try:
                os.ftruncate(fd, self.BUFFER_BYTES)
                self._buffer = mmap.mmap(fd, self.BUFFER_BYTES)
            finally:
                os.close(fd)
            self._process = subprocess.Popen(
                [sys.executable, "-m", "sim_backends.render_worker"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
            )
            self._send((self.params, self.seed, self._buffer_path))

    def _send(self, obj: object) -> None:
        assert self._process is not None and self._process.stdin is not None
        pickle.dump(obj, self._process.stdin, protocol=pickle.HIGHEST_PROTOCOL)
        self._process.stdin.flush()

    def __call__(
        self,
        cylinders: Sequence[Cylinder],
        camera_model: CameraModel,
        roi: tuple[int, int, int, int],
        rng: np.random.Generator,
        binning: tuple[int, int] = (1, 1),
    ) -> np.ndarray:
        bh, bv = binning
        if bh != bv:
            raise ValueError(f"native binned rendering needs square binning, got {binning}")
        self.start()
        request = (
            [(c.base, c.axis, c.length, c.diameter) for c in cylinders],
            (camera_model.J, camera_model.c, camera_model.width, camera_model.height),
            tuple(int(v) for v in roi),
            int(bh),
        )
        with self._lock:
            if self._process is None or self._process.stdout is None:
                raise RuntimeError("render worker closed")
            try:
                self._send(request)
                reply = pickle.load(self._process.stdout)
            except (OSError, EOFError, pickle.UnpicklingError) as err:
                raise RuntimeError(f"render worker (pid {self._process.pid}) died: {err!r}") from err
            if isinstance(reply, Exception):
                raise reply
            shape, dtype = reply
            assert self._buffer is not None
            # A copy: the buffer is the worker's again with the next request.
            return self._pool.copy(np.ndarray(shape, np.dtype(dtype), buffer=self._buffer))

    def close(self) -> None:
        with self._lock:
            process, self._process = self._process, None
        if process is None:
            return
        try:
            assert process.stdin is not None
            pickle.dump(None, process.stdin)
            process.stdin.close()
        except OSError:
            pass
        try:
            process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        if process.stdout is not None:
            process.stdout.close()
        buffer, self._buffer = self._buffer, None
        if buffer is not None:
            buffer.close()
        path, self._buffer_path = self._buffer_path, None
        if path is not None:
            try:
                os.unlink(path)
            except OSError:
                pass


if __name__ == "__main__":
    _serve(sys.stdin.buffer, sys.stdout.buffer)
