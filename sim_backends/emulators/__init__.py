"""Wire-level emulators of the rig's stage controllers, for CI and desk work.

Each emulator speaks its controller's protocol byte for byte over ``sim_backends.motion.SimAxis``
objects handed in from outside (so the simulated world and cameras see the same axes), with
fault knobs in ``EmulatorFaults``. Transports (``transport``): a pyserial URL
``microrig://<name>`` (after ``install_url_handler()``) and a pty pair (``PtyServer``), which a
real ``serial.Serial`` opens as ``/dev/pts/N``.
"""

from sim_backends.emulators.base import EmulatorFaults, LineEmulator
from sim_backends.emulators.transport import PtyServer, install_url_handler, register_url, unregister_url

__all__ = [
    "EmulatorFaults",
    "LineEmulator",
    "PtyServer",
    "install_url_handler",
    "register_url",
    "unregister_url",
]
