"""The ``microrig`` command line: the composition root, the only place that wires the daemon to
the simulators and the calibration wizard."""
