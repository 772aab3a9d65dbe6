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

The frame buffer is a memfd (an unnamed file in RAM; an unlinked temporary file where the OS
has no memfd) whose descriptor the child inherits: it has no name in ``/dev/shm`` or anywhere,
so nothing outlives the two processes, however they end (a named buffer was left behind, 10 MB
per camera, by every SIGKILL of the daemon). A daemon killed outright closes the child's stdin:
the child sees EOF and exits.

A worker that dies (killed, crashed) fails the render it was asked for, or the next one if it
died between renders (the camera's fault, so the death is an event), and is replaced by the next
:meth:`ProcessRenderer.start`, which the camera's reopen calls.

A worker ignores SIGINT: a Ctrl-C at the terminal reaches the whole process group, and the
daemon shuts its workers down itself (no KeyboardInterrupt traceback from them).

Binning is rendered natively (``renders_binned``): a square ``b x b`` binning renders the
binned camera model (:func:`daemon.vision.binning.binned_camera`) with the PSF, defocus blur
and noise scaled to binned pixels (blur / b; a mean of b^2 pixels has b^2 times the
electrons and 1/b the read noise), so a 2x2-binned frame costs a quarter of a full one.
"""

from __future__ import annotations

import mmap
import os
import pickle
import signal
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
    """The child's loop: (params, seed, frame buffer descriptor) once, then requests until EOF
    or None."""
    from sim_backends.render import render

    _realtime()
    params, seed, buffer_fd = pickle.load(inp)
    buffer = mmap.mmap(buffer_fd, 0)
    os.close(buffer_fd)  # the mapping keeps the memory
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


#: The child's program: SIGINT ignored before anything else is imported. A Ctrl-C at the
#: terminal reaches the whole foreground process group; the daemon shuts its workers down itself
#: (EOF on their stdin), so a worker must neither die first nor print a KeyboardInterrupt
#: traceback. (The disposition cannot be set in the parent: SIG_IGN is inherited by exec, but
#: the daemon must keep its own handler, and preexec_fn is unsafe in a threaded process.)
_CHILD = (
    "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); "
    "from sim_backends.render_worker import main; main()"
)


def main() -> None:
    """The worker process's entry point (see :data:`_CHILD`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _serve(sys.stdin.buffer, sys.stdout.buffer)


def frame_buffer(size: int) -> int:
    """A descriptor of ``size`` bytes of RAM with no name in any file system (see the module
    docstring), not inherited unless passed on (``pass_fds``)."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("microrig-render", os.MFD_CLOEXEC)
    else:  # no memfd: a temporary file unlinked at once
        with tempfile.TemporaryFile(dir="/dev/shm" if os.path.isdir("/dev/shm") else None) as f:
            fd = os.dup(f.fileno())
    try:
        os.ftruncate(fd, size)
    except BaseException:
        os.close(fd)
        raise
    return fd


class ProcessRenderer:
    """A render function backed by one child process (started on first use or by
    :meth:`start`, which also replaces a dead one; :meth:`close`)."""

    renders_binned = True

    #: The frame buffer holds a full 2448x2050 16-bit frame (the larger sensor).
    BUFFER_BYTES = 2448 * 2050 * 2

    def __init__(self, params: RenderParams | None = None, seed: int = 0) -> None:
        self.params = params or RenderParams()
        self.seed = seed
        self._lock = threading.Lock()
        self._process: subprocess.Popen[bytes] | None = None
        self._buffer: mmap.mmap | None = None
        self._pool = FramePool()  # frames out of the shared buffer, reused once released
        #: Workers started so far (a respawn after a death counts one more).
        self.spawned = 0

    @property
    def pid(self) -> int | None:
        """The current worker's process id (None before the first start or after close)."""
        process = self._process
        return None if process is None else process.pid

    def start(self) -> None:
        """Start the worker, or a new one if it died (idempotent while it runs)."""
        with self._lock:
            if self._process is not None:
                if self._process.poll() is None:
                    return
                self._discard()  # dead: replaced below
            # A plain child interpreter (not multiprocessing): no fork of a threaded daemon and
            # no re-import of the caller's __main__.
            fd = frame_buffer(self.BUFFER_BYTES)
            try:
                buffer = mmap.mmap(fd, self.BUFFER_BYTES)
                try:
                    process = subprocess.Popen(
                        [sys.executable, "-c", _CHILD],
                        stdin=subprocess.PIPE,
                        stdout=subprocess.PIPE,
                        pass_fds=(fd,),
                    )
                except BaseException:
                    buffer.close()
                    raise
            finally:
                os.close(fd)  # both processes keep it through their mappings only
            self._process, self._buffer = process, buffer
            self.spawned += 1
            try:
                self._send((self.params, self.seed, fd))  # the same descriptor in the child
            except OSError as err:
                self._discard()
                raise RuntimeError(f"render worker (pid {process.pid}) refused its setup: {err!r}") from err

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
        with self._lock:
            # A worker that died between renders is reported, not replaced here: the camera's
            # fault (and its reopen, which calls start()) is how the death becomes an event.
            process = self._process
            if process is not None and process.poll() is not None:
                pid, how = process.pid, self._discard()
                raise RuntimeError(f"render worker (pid {pid}) died ({how}) between renders")
        if process is None:
            self.start()  # the first use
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
                pid, how = self._process.pid, self._discard()
                raise RuntimeError(f"render worker (pid {pid}) died ({how}): {err!r}") from err
            if isinstance(reply, Exception):
                raise reply
            shape, dtype = reply
            assert self._buffer is not None
            # A copy: the buffer is the worker's again with the next request.
            return self._pool.copy(np.ndarray(shape, np.dtype(dtype), buffer=self._buffer))

    def _discard(self) -> str:
        """Reap a worker that failed (killed if it still runs) and drop its buffer; says how it
        ended. Caller holds ``_lock``."""
        process, self._process = self._process, None
        buffer, self._buffer = self._buffer, None
        if buffer is not None:
            buffer.close()
        if process is None:
            return "not running"
        if process.poll() is None:
            process.kill()
        code = process.wait()
        for pipe in (process.stdin, process.stdout):
            if pipe is not None:
                try:
                    pipe.close()
                except OSError:
                    pass
        if code < 0:
            try:
                return f"killed by {signal.Signals(-code).name}"
            except ValueError:
                return f"killed by signal {-code}"
        return f"exit status {code}"

    def close(self) -> None:
        with self._lock:
            process, self._process = self._process, None
            buffer, self._buffer = self._buffer, None
        if buffer is not None:
            buffer.close()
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


if __name__ == "__main__":
    main()
