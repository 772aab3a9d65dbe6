"""Compiled body of :func:`daemon.control.law.control_batch` (numba ``njit``): one loop over
runs and obstacles on plain floats, so a single 50 Hz step costs microseconds and a batch of
thousands of runs needs no temporaries. The maths is documented in :mod:`daemon.control.law`;
``tests/control/reference_law.py`` holds an independent array (numpy) formulation that the
tests compare this kernel with.

Input checks happen here too (one pass, no temporaries): on the first non-finite value the
kernel writes ``(field, run, obstacle)`` into ``error`` and returns without computing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Indices into the ``params`` vector.
P_MARGIN, P_EPS_S, P_KAPPA, P_DELTA, P_DETACH_V, P_DETACH_K, P_MAX_SPEED, P_CONTACT = range(8)
P_COS_PAR, P_STILL, P_WINDOW, P_PROGRESS, P_FAR, P_ON, P_OFF, P_DT = range(8, 16)
P_ROT_LEN = 16
N_PARAMS = 17
BARRIER_SWEEPS = 20

# Slots of one (run, obstacle) record of law_kernel's ``obs``: the pair (obstacle k, body b) of
# :class:`daemon.control.law.ObstacleArrays`, in the law's frame. A 3-vector takes 3 slots.
O_DIST = 0  #: clearance >= 0, m
O_PEN = 1  #: overlap depth >= 0, m (0 when apart)
O_NORMAL = 2  #: 3 slots: unit vector along which b must move to get away from the obstacle
O_POINT_B = 5  #: 3 slots: closest (or witness) point on b, m
O_POINT_OBS = 8  #: 3 slots: closest (or witness) point on the obstacle, m
O_AXIS = 11  #: 3 slots: the obstacle's main axis d_k, unit vector
O_BASE = 14  #: 3 slots: the obstacle's end-disk centre C0_k, m
O_VEL = 17  #: 3 slots: the obstacle's velocity, m/s
OBS_WIDTH = O_VEL + 3  # floats per record: 20

# Field codes written into ``error[0]``.
FIELDS = (
    "state", "rate", "goal", "obstacles.distance", "obstacles.penetration", "obstacles.normal",
    "obstacles.point_b", "obstacles.point_obstacle", "obstacles.axis", "obstacles.base",
    "obstacles.velocity",
)  # fmt: skip


@njit(cache=True)
def _finite_rows(a, code, m, k, error):
    for i in range(a.shape[-1]):
        if not math.isfinite(a[i]):
            error[0] = code
            error[1] = m
            error[2] = k
            return False
    return True


@njit(cache=True)
def _check(state, rate, goal, dist, pen, normal, pb, po, axis, base, vel, valid, error):
    M, K = dist.shape
    for m in range(M):
        if not _finite_rows(state[m], 0, m, -1, error):
            return False
        if not _finite_rows(rate[m], 1, m, -1, error):
            return False
        if not _finite_rows(goal[m], 2, m, -1, error):
            return False
        for k in range(K):
            if not valid[m, k]:
                continue
            if not math.isfinite(dist[m, k]):
                error[0], error[1], error[2] = 3, m, k
                return False
            if not math.isfinite(pen[m, k]):
                error[0], error[1], error[2] = 4, m, k
                return False
            for code, arr in ((5, normal), (6, pb), (7, po), (8, axis), (9, base), (10, vel)):
                if not _finite_rows(arr[m, k], code, m, k, error):
                    return False
    return True


@njit(cache=True)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True)
def _wrap(x):
    return (x + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def _omega(alpha, beta, ra, rb):
    """Axis d(alpha, beta) and the rotation rate d x d_dot for angle rates (ra, rb)."""
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    d0, d1, d2 = ca * sb, -sa, ca * cb
    dd0 = -sa * sb * ra + ca * cb * rb
    dd1 = -ca * ra
    dd2 = -sa * cb * ra - ca * sb * rb
    w0, w1, w2 = _cross(d0, d1, d2, dd0, dd1, dd2)
    return d0, d1, d2, w0, w1, w2


@njit(cache=True)
def law_kernel(x3, obs, valid, K_pp, K_pd, K_rs, K_rd, params, mem_stuck, mem_f, u, flags, new, error):
    """x3 = (state, rate, goal) (3, M, 5); obs (M, K, OBS_WIDTH) per pair: distance, penetration,
    normal (3), point_b (3), point_obstacle (3), axis (3), base (3), velocity (3) (``O_*``); mem_f =
    (blocked, free, best, since) (4, M). Outputs: u = (u_a, u_r, u_s, u_d) (4, M, 5); flags =
    (repulsion, stuck, contact, new stuck) (4, M); new = new mem_f (4, M). (Packed: fewer
    arguments make the per-call dispatch cheap.)"""
    state, rate, goal = x3[0], x3[1], x3[2]
    dist, pen = obs[:, :, O_DIST], obs[:, :, O_PEN]
    normal = obs[:, :, O_NORMAL : O_NORMAL + 3]
    pb = obs[:, :, O_POINT_B : O_POINT_B + 3]
    po = obs[:, :, O_POINT_OBS : O_POINT_OBS + 3]
    axis = obs[:, :, O_AXIS : O_AXIS + 3]
    base = obs[:, :, O_BASE : O_BASE + 3]
    vel = obs[:, :, O_VEL : O_VEL + 3]
    mem_blocked, mem_free, mem_best, mem_since = mem_f[0], mem_f[1], mem_f[2], mem_f[3]
    u_a, u_r, u_s, u_d = u[0], u[1], u[2], u[3]
    f_rep, f_stuck, f_contact, n_stuck = flags[0], flags[1], flags[2], flags[3]
    n_blocked, n_free, n_best, n_since = new[0], new[1], new[2], new[3]
    if not _check(state, rate, goal, dist, pen, normal, pb, po, axis, base, vel, valid, error):
        return
    M, K = dist.shape
    r = params[P_MARGIN]
    dt = params[P_DT]
    kappa, delta = params[P_KAPPA], params[P_DELTA]
    s_k = np.empty(K)
    n_k = np.empty((K, 3))
    n_raw = np.empty(K)
    dd_k = np.empty((K, 3))
    err = np.empty(5)
    total = np.empty(5)
    for m in range(M):
        # attraction
        for i in range(5):
            err[i] = state[m, i] - goal[m, i]
        err[3] = _wrap(err[3])
        err[4] = _wrap(err[4])
        for i in range(5):
            acc = 0.0
            for j in range(5):
                acc -= K_pp[i, j] * err[j] + K_pd[i, j] * rate[m, j]
            u_a[m, i] = acc
        if params[P_MAX_SPEED] > 0.0:
            sp = math.sqrt(u_a[m, 0] ** 2 + u_a[m, 1] ** 2 + u_a[m, 2] ** 2)
            if sp > params[P_MAX_SPEED]:
                sc = params[P_MAX_SPEED] / sp
                for i in range(3):
                    u_a[m, i] *= sc
        a0, a1, a2 = u_a[m, 0], u_a[m, 1], u_a[m, 2]
        ua_speed = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        c0, c1, c2 = state[m, 0], state[m, 1], state[m, 2]
        db0, db1, db2, w0, w1, w2 = _omega(state[m, 3], state[m, 4], rate[m, 3], rate[m, 4])

        # repulsion spring + damper, and what the stuck detector needs
        rep = False
        opposed = False
        near = False
        r0 = r1 = r2 = 0.0
        for k in range(K):
            if not valid[m, k]:
                s_k[k] = math.inf
                n_raw[k] = 0.0
                continue
            s = -pen[m, k] if pen[m, k] > 0.0 else dist[m, k]
            s_k[k] = s
            x0, x1, x2 = normal[m, k, 0], normal[m, k, 1], normal[m, k, 2]
            ln = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            n_raw[k] = ln
            inv = 1.0 / max(ln, 1e-300)
            n0, n1, n2 = x0 * inv, x1 * inv, x2 * inv
            n_k[k, 0], n_k[k, 1], n_k[k, 2] = n0, n1, n2
            if s <= 2.0 * r:
                near = True
            if s <= r:
                rep = True
                q0, q1, q2 = _cross(w0, w1, w2, pb[m, k, 0] - c0, pb[m, k, 1] - c1, pb[m, k, 2] - c2)
                pd0 = rate[m, 0] + q0 - vel[m, k, 0]
                pd1 = rate[m, 1] + q1 - vel[m, k, 1]
                pd2 = rate[m, 2] + q2 - vel[m, k, 2]
                sp0, sp1, sp2 = (r - s) * n0, (r - s) * n1, (r - s) * n2
                r0 += K_rs[0, 0] * sp0 + K_rs[0, 1] * sp1 + K_rs[0, 2] * sp2
                r1 += K_rs[1, 0] * sp0 + K_rs[1, 1] * sp1 + K_rs[1, 2] * sp2
                r2 += K_rs[2, 0] * sp0 + K_rs[2, 1] * sp1 + K_rs[2, 2] * sp2
                r0 -= K_rd[0, 0] * pd0 + K_rd[0, 1] * pd1 + K_rd[0, 2] * pd2
                r1 -= K_rd[1, 0] * pd0 + K_rd[1, 1] * pd1 + K_rd[1, 2] * pd2
                r2 -= K_rd[2, 0] * pd0 + K_rd[2, 1] * pd1 + K_rd[2, 2] * pd2
                if a0 * n0 + a1 * n1 + a2 * n2 < -params[P_COS_PAR] * ua_speed:
                    opposed = True

        # stuck detection with hysteresis
        rs = math.sqrt(rate[m, 0] ** 2 + rate[m, 1] ** 2 + rate[m, 2] ** 2)
        still = rep and rs < params[P_STILL] * ua_speed
        pos_err = math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
        best = mem_best[m]
        since = mem_since[m]
        if pos_err < best * (1.0 - params[P_PROGRESS]):
            best = pos_err
            since = 0.0
        else:
            since = since + dt
        no_progress = since >= params[P_WINDOW] and pos_err > params[P_FAR] * r and near
        blocked = (rep and (opposed or still)) or no_progress
        blocked_time = mem_blocked[m] + dt if blocked else 0.0
        was = mem_stuck[m]
        switch_on = (not was) and blocked_time >= params[P_ON]
        free_time = mem_free[m] + dt if (was and not blocked) else 0.0
        switch_off = was and free_time >= params[P_OFF]
        stuck = (was or switch_on) and not switch_off
        if switch_on:
            since = 0.0
            best = pos_err

        # stuck push along the obstacles' shells
        s0 = s1 = s2 = 0.0
        if stuck:
            for k in range(K):
                if not valid[m, k] or s_k[k] > 2.0 * r:
                    continue
                e0, e1, e2 = axis[m, k, 0], axis[m, k, 1], axis[m, k, 2]
                t0, t1, t2 = _cross(a0, a1, a2, e0, e1, e2)
                tl = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
                if tl > 0.2 * ua_speed:
                    s0 += t0 / tl
                    s1 += t1 / tl
                    s2 += t2 / tl
                    continue
                h0, h1, h2 = c0 - base[m, k, 0], c1 - base[m, k, 1], c2 - base[m, k, 2]
                along = h0 * e0 + h1 * e1 + h2 * e2
                h0, h1, h2 = h0 - along * e0, h1 - along * e1, h2 - along * e2
                hl = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
                if hl > 1e-9:
                    s0 += h0 / hl
                    s1 += h1 / hl
                    s2 += h2 / hl
                    continue
                if abs(e0) < 0.9:
                    p0, p1, p2 = _cross(e0, e1, e2, 1.0, 0.0, 0.0)
                else:
                    p0, p1, p2 = _cross(e0, e1, e2, 0.0, 1.0, 0.0)
                pl = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
                if pl > 1e-12:
                    s0 += p0 / pl
                    s1 += p1 / pl
                    s2 += p2 / pl
                else:
                    s0 += 1.0
            gain = params[P_EPS_S] * ua_speed
            s0, s1, s2 = gain * s0, gain * s1, gain * s2

        # detach direction per obstacle, and the detach push on contact
        d0 = d1 = d2 = 0.0
        contact = False
        for k in range(K):
            if not valid[m, k]:
                dd_k[k, 0] = dd_k[k, 1] = dd_k[k, 2] = 0.0
                continue
            if n_raw[k] > 0.5:
                x0, x1, x2 = n_k[k, 0], n_k[k, 1], n_k[k, 2]
            else:
                g0, g1, g2 = pb[m, k, 0] - po[m, k, 0], pb[m, k, 1] - po[m, k, 1], pb[m, k, 2] - po[m, k, 2]
                gl = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
                if gl > 1e-12:
                    x0, x1, x2 = g0 / gl, g1 / gl, g2 / gl
                else:
                    e0, e1, e2 = axis[m, k, 0], axis[m, k, 1], axis[m, k, 2]
                    cs = db0 * e0 + db1 * e1 + db2 * e2
                    i0, i1, i2 = _cross(e0, e1, e2, db0, db1, db2)
                    b0, b1, b2 = _cross(db0, db1, db2, i0, i1, i2)
                    bl = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
                    if abs(cs) > 0.7 or bl < 1e-9:
                        x0, x1, x2 = -db0, -db1, -db2
                    else:
                        x0, x1, x2 = b0 / bl, b1 / bl, b2 / bl
            dd_k[k, 0], dd_k[k, 1], dd_k[k, 2] = x0, x1, x2
            if s_k[k] <= params[P_CONTACT]:
                contact = True
                speed = params[P_DETACH_V] + params[P_DETACH_K] * pen[m, k]
                d0 += speed * x0
                d1 += speed * x1
                d2 += speed * x2

        # approach limit: the barrier part of the repulsion
        for i in range(5):
            total[i] = u_a[m, i]
        total[0] += r0 + s0 + d0
        total[1] += r1 + s1 + d1
        total[2] += r2 + s2 + d2
        # d(axis)/d(alpha), d(axis)/d(beta) at the measured posture
        sa, ca = math.sin(state[m, 3]), math.cos(state[m, 3])
        sb, cb = math.sin(state[m, 4]), math.cos(state[m, 4])
        ja0, ja1, ja2 = -sa * sb, -ca, -sa * cb
        jb0, jb1, jb2 = ca * cb, 0.0, -ca * sb
        inv_l2 = 1.0 / (params[P_ROT_LEN] * params[P_ROT_LEN])
        bar = np.zeros(5)
        for _sweep in range(BARRIER_SWEEPS):
            worst = 0.0
            _, _, _, tw0, tw1, tw2 = _omega(state[m, 3], state[m, 4], total[3], total[4])
            for k in range(K):
                if not valid[m, k]:
                    continue
                if n_raw[k] > 0.0:
                    nb0, nb1, nb2 = n_k[k, 0], n_k[k, 1], n_k[k, 2]
                else:
                    nb0, nb1, nb2 = dd_k[k, 0], dd_k[k, 1], dd_k[k, 2]
                l0, l1, l2 = pb[m, k, 0] - c0, pb[m, k, 1] - c1, pb[m, k, 2] - c2
                q0, q1, q2 = _cross(tw0, tw1, tw2, l0, l1, l2)
                v0 = total[0] + q0 - vel[m, k, 0]
                v1 = total[1] + q1 - vel[m, k, 1]
                v2 = total[2] + q2 - vel[m, k, 2]
                approach = -(v0 * nb0 + v1 * nb1 + v2 * nb2)
                deficit = approach - kappa * (s_k[k] - delta)
                if deficit <= 0.0:
                    continue
                worst = max(worst, deficit)
                # gradient of the clearance rate w.r.t. the angle rates: J^T ((lever x n) x d)
                x0, x1, x2 = _cross(l0, l1, l2, nb0, nb1, nb2)
                m0, m1, m2 = _cross(x0, x1, x2, db0, db1, db2)
                ga = ja0 * m0 + ja1 * m1 + ja2 * m2
                gb = jb0 * m0 + jb1 * m1 + jb2 * m2
                lam = deficit / (1.0 + (ga * ga + gb * gb) * inv_l2)
                corr = (lam * nb0, lam * nb1, lam * nb2, lam * ga * inv_l2, lam * gb * inv_l2)
                for i in range(5):
                    bar[i] += corr[i]
                    total[i] += corr[i]
                _, _, _, tw0, tw1, tw2 = _omega(state[m, 3], state[m, 4], total[3], total[4])
            if worst <= 0.0:
                break

        u_r[m, 0], u_r[m, 1], u_r[m, 2] = r0 + bar[0], r1 + bar[1], r2 + bar[2]
        u_r[m, 3], u_r[m, 4] = bar[3], bar[4]
        u_s[m, 0], u_s[m, 1], u_s[m, 2] = s0, s1, s2
        u_d[m, 0], u_d[m, 1], u_d[m, 2] = d0, d1, d2
        for i in (3, 4):
            u_s[m, i] = 0.0
            u_d[m, i] = 0.0
        f_rep[m] = rep
        f_stuck[m] = stuck
        f_contact[m] = contact
        n_stuck[m] = stuck
        n_blocked[m] = blocked_time
        n_free[m] = free_time
        n_best[m] = best
        n_since[m] = since
