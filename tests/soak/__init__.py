"""The soak (issue 7): ``python -m tests.soak --duration S`` (``make soak DURATION=S``) runs the
daemon on the simulated rig with random goals and random injected faults and reports timing,
faults survived, collisions and memory growth; see :mod:`tests.soak.harness`."""
