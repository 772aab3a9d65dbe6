"""Real-time priority for the calling thread: the one SCHED_FIFO request of the stage I/O
workers, the camera acquisition threads and the daemon's loop thread.

Asks for its own native thread id only (never the whole process), and never fails: when the
request is not permitted (no CAP_SYS_NICE / rtprio limit) or not supported (not Linux) the
thread runs on at normal priority and the returned text says why, for status and logs.
"""

from __future__ import annotations

import os
import threading


def request_fifo(priority: int | None, *, error_type_only: bool = False) -> str:
    """Ask SCHED_FIFO ``priority`` for the calling thread; ``None``: don't ask. Returns what it
    got: ``"SCHED_FIFO <p>"`` or ``"normal priority (...)"`` with the reason (the error's repr,
    or only its type's name with ``error_type_only``)."""
    if priority is None:
        return "normal priority (not requested)"
    try:
        os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as err:  # no CAP_SYS_NICE, or not Linux
        why = err.__class__.__name__ if error_type_only else repr(err)
        return f"normal priority (SCHED_FIFO {priority} not permitted: {why})"
    return f"SCHED_FIFO {priority}"
