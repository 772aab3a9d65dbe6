"""Parameters of the collision-avoiding controller (paper section IV), with their units.

Every gain acts on SI values: the control output u is a velocity of body b (m/s for the three
positions, rad/s for the two axis angles), so ``K_pp``, ``K_rs`` are in 1/s and ``K_pd``,
``K_rd`` are dimensionless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _matrix(value: object, n: int, name: str) -> np.ndarray:
    m = np.array(value, dtype=float)
    if m.ndim == 0:
        m = float(m) * np.eye(n)
    if m.shape != (n, n) or not np.all(np.isfinite(m)):
        raise ValueError(f"ControlGains.{name}: expected a finite scalar or {n}x{n} matrix, got {value!r}")
    m.flags.writeable = False
    return m


def _positive(value: float, name: str, allow_zero: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"ControlGains.{name}: expected a finite number {bound}, got {value!r}")
    return v


@dataclass(frozen=True)
class StuckSettings:
    """Detection of the stuck state (eq. 56) and its hysteresis.

    b counts as *blocked* in a step when it is inside some repulsion region and either the
    attraction points into that obstacle (within ``parallel_angle`` of the inward normal: the
    attraction is counteracted by the repulsion) or b hardly moves (speed below
    ``still_fraction`` of the attraction's speed: still, or oscillating in place), or when b
    made no progress (position error shrank by less than ``progress_fraction`` of itself) for
    ``progress_window`` s while farther than ``far_factor * r`` from the goal with an obstacle
    within ``2 r``. The stuck force switches on after ``on_time`` s of being blocked and off
    after ``off_time`` s without being blocked (the hysteresis that stops it chattering).
    """

    parallel_angle: float = math.radians(12.0)
    still_fraction: float = 0.1
    progress_window: float = 2.0
    progress_fraction: float = 0.02
    far_factor: float = 2.0
    on_time: float = 0.3
    off_time: float = 0.6

    def __post_init__(self) -> None:
        for name in ("parallel_angle", "progress_window", "on_time", "off_time", "far_factor"):
            _positive(getattr(self, name), f"stuck.{name}")
        for name in ("still_fraction", "progress_fraction"):
            _positive(getattr(self, name), f"stuck.{name}", allow_zero=True)


@dataclass(frozen=True)
class ControlGains:
    """Gains and thresholds of ``u = u_a + u_r + u_s + u_d``.

    Attributes:
        K_pp, K_pd: attraction PD gains on the 5-D state error (eq. 55), 5x5 (1/s, -).
        K_rs, K_rd: repulsion spring and damper (eq. 53), 3x3 (1/s, -).
        margin: r, the depth of the repulsion region around every obstacle (m).
        eps_s: epsilon_s of eq. 56: stuck push speed as a fraction of |u_a| (-).
        barrier_rate: kappa (1/s) of the repulsion's approach limit: the closest points of b and
            an obstacle may approach at most at ``kappa (clearance - barrier_clearance)``. With
            the paper's weak spring (K_rs = K_pp) the attraction alone would drive b into a; this
            limit, part of u_r, is what guarantees the clearance. Keep ``kappa * dt < 1``.
        barrier_clearance: delta (m), the clearance the limit defends (< margin).
        barrier_rotation_length: l (m), how the limit shares a correction between translation
            and the axis-angle rates: the least change of u in the metric |dv|^2 + l^2 |dw|^2,
            so a closest point far out on b's axis (lever arm > l) is saved mostly by slowing
            or reversing the posture change. Without it b squeezed between two bodies while
            turning could not be stopped by translation alone.
        detach_speed: speed (m/s) of the detach push at zero penetration depth.
        detach_gain: extra detach speed per metre of penetration depth (1/s).
        max_speed: cap (m/s) on the translational attraction, or None (the paper has none).
        contact_tolerance: clearance (m) below which the bodies count as in contact.
        stuck: the stuck detector's thresholds.
    """

    K_pp: np.ndarray
    K_pd: np.ndarray
    K_rs: np.ndarray
    K_rd: np.ndarray
    margin: float
    eps_s: float = 0.5
    barrier_rate: float = 4.0
    barrier_clearance: float | None = None
    barrier_rotation_length: float = 2e-3
    detach_speed: float = 1e-4
    detach_gain: float = 1.0
    max_speed: float | None = None
    contact_tolerance: float = 0.0
    stuck: StuckSettings = field(default_factory=StuckSettings)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K_pp", _matrix(self.K_pp, 5, "K_pp"))
        object.__setattr__(self, "K_pd", _matrix(self.K_pd, 5, "K_pd"))
        object.__setattr__(self, "K_rs", _matrix(self.K_rs, 3, "K_rs"))
        object.__setattr__(self, "K_rd", _matrix(self.K_rd, 3, "K_rd"))
        margin = _positive(self.margin, "margin")
        object.__setattr__(self, "margin", margin)
        object.__setattr__(self, "eps_s", _positive(self.eps_s, "eps_s", allow_zero=True))
        object.__setattr__(self, "barrier_rate", _positive(self.barrier_rate, "barrier_rate"))
        clearance = 0.4 * margin if self.barrier_clearance is None else self.barrier_clearance
        clearance = _positive(clearance, "barrier_clearance", allow_zero=True)
        if clearance >= margin:
            raise ValueError(f"ControlGains.barrier_clearance: must be < margin ({margin}), got {clearance}")
        object.__setattr__(self, "barrier_clearance", clearance)
        object.__setattr__(
            self,
            "barrier_rotation_length",
            _positive(self.barrier_rotation_length, "barrier_rotation_length"),
        )
        object.__setattr__(self, "detach_speed", _positive(self.detach_speed, "detach_speed"))
        object.__setattr__(self, "detach_gain", _positive(self.detach_gain, "detach_gain", allow_zero=True))
        if self.max_speed is not None:
            object.__setattr__(self, "max_speed", _positive(self.max_speed, "max_speed"))
        object.__setattr__(
            self, "contact_tolerance", _positive(self.contact_tolerance, "contact_tolerance", allow_zero=True)
        )


def paper_gains(margin: float = 0.5e-3, **overrides: object) -> ControlGains:
    """Section V's gains: K_pp = 0.3 I5, K_pd = 0.002 I5, K_rs = 0.3 I3, K_rd = 0.02 I3."""
    params: dict[str, object] = dict(K_pp=0.3, K_pd=0.002, K_rs=0.3, K_rd=0.02, margin=margin)
    params.update(overrides)
    return ControlGains(**params)  # type: ignore[arg-type]
