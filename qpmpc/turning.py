r"""Attitude between inspection points when thrusters have failed (issue 12 item 2/3).

With a thruster gone, some body directions can no longer be pushed along without a torque (with
thruster 0 of the reference vehicle stuck off, nothing pushes along body +x with zero torque). At
the points' attitudes a leg's direction may then need exactly such a push: the flyby of
``missions/gateway.yaml`` with thruster 0 off stalled 35 s at WP5, whose outgoing leg points
along body (+0.29, 0.65, 0.70). The real-time iteration cannot find the turn by itself: at rest
with no thrust, the linearized dynamics have no coupling from attitude to translation (the
derivative of ``R(q) a`` is zero at ``a = 0``), so no QP shows that turning helps.

So between points the reference attitude is turned, where needed, to one from which the
remaining thrusters can push both ways along the leg (accelerate and brake), and the attitude
tracking weight is lowered there (a preference, not a requirement). At each inspection point the
reference is the point's attitude and the full weight applies.

* :func:`force_capability`: the largest force along each body direction the usable thrusters
  make with zero torque (a small LP per direction, scipy's HiGHS).
* :func:`choose_turns`: per leg, the smallest body rotation from the slerped reference after which
  both ``+d`` and ``-d`` are pushable (searched over axes and angles up to 180 degrees).
* :class:`TurnedPath`: the blended path whose attitude is the slerp turned by
  ``Exp(w(s) delta_leg)``, with ``w`` ramping 0 -> 1 -> 0 along the leg (0 within ``hold`` of each
  point), its body rate, and a speed limit that keeps the ramp's rate within the limit.
"""

from __future__ import annotations

import numpy as np

from .path import BlendedPath
from .rotation import quat_exp, quat_mul, quat_to_rot


def sphere_directions(n: int) -> np.ndarray:
    """``n`` unit vectors spread evenly on the sphere (Fibonacci lattice), ``(n, 3)``."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = np.pi * (1.0 + 5 ** 0.5) * k
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def force_capability(allocation: np.ndarray, u_low: np.ndarray, u_high: np.ndarray, dirs: np.ndarray,
                     cone: float = 0.0) -> np.ndarray:
    """``(m,)``: for each body direction ``b`` (rows of ``dirs``, unit), the largest ``alpha >= 0``
    with ``M_tau u = 0``, ``u_low <= u <= u_high`` and the force ``M_F u`` within ``cone * alpha``
    of ``alpha b`` in every component (``cone = 0``: exactly along ``b``). 0 if none: the
    direction cannot be pushed along without a torque. A small ``cone`` counts a push a few
    degrees off as a push along ``b`` (what tracking absorbs): with an axis that has no
    zero-torque push at all, no direction with a component along it is exactly pushable.

    The ``m`` programs are independent, so they are solved as one block-diagonal LP (maximize
    the sum of the ``alpha``: each block's optimum is its own), one HiGHS call instead of ``m``
    (0.28 s -> a few ms for 200 directions; scipy's per-call overhead was the cost). When some
    direction has no feasible point at all (only possible with a stuck-on thruster whose torque
    cannot be cancelled while pushing along it) the joint LP is infeasible, and the directions
    are solved one by one as before (:func:`_force_capability_each`)."""
    from scipy.optimize import linprog
    from scipy.sparse import block_diag, csc_matrix

    M = np.asarray(allocation, dtype=float)
    dirs = np.atleast_2d(np.asarray(dirs, dtype=float))
    m, n = len(dirs), M.shape[1]
    if m == 0:
        return np.zeros(0)
    if m == 1:
        return _force_capability_each(M, u_low, u_high, dirs, cone)
    c = np.tile(np.r_[np.zeros(n), -1.0], m)
    bounds = np.tile(np.column_stack([np.r_[np.asarray(u_low, dtype=float), 0.0],
                                      np.r_[np.asarray(u_high, dtype=float), np.inf]]), (m, 1))
    if cone > 0.0:
        eq = [np.hstack([M[3:], np.zeros((3, 1))])] * m
        ub = [np.vstack([np.hstack([M[:3], (-b - cone)[:, None]]), np.hstack([-M[:3], (b - cone)[:, None]])])
              for b in dirs]
        res = linprog(c, A_ub=csc_matrix(block_diag(ub)), b_ub=np.zeros(6 * m), A_eq=csc_matrix(block_diag(eq)),
                      b_eq=np.zeros(3 * m), bounds=bounds, method="highs")
    else:
        blocks = []
        for b in dirs:
            A = np.zeros((6, n + 1))
            A[:, :n] = M
            A[:3, n] = -b
            blocks.append(A)
        res = linprog(c, A_eq=csc_matrix(block_diag(blocks)), b_eq=np.zeros(6 * m), bounds=bounds, method="highs")
    if res.status != 0:
        return _force_capability_each(M, u_low, u_high, dirs, cone)
    return np.maximum(res.x.reshape(m, n + 1)[:, n], 0.0)


def _force_capability_each(M: np.ndarray, u_low, u_high, dirs: np.ndarray, cone: float) -> np.ndarray:
    """:func:`force_capability` one LP per direction (an infeasible direction gives 0)."""
    from scipy.optimize import linprog

    n = M.shape[1]
    out = np.zeros(len(dirs))
    c = np.zeros(n + 1)
    c[-1] = -1.0
    bounds = [(float(lo), float(hi)) for lo, hi in zip(u_low, u_high)] + [(0.0, None)]
    Aeq = np.zeros((3, n + 1))
    Aeq[:, :n] = M[3:]
    for i, b in enumerate(dirs):
        if cone > 0.0:
            # M_F u - alpha b <= cone alpha and -(M_F u - alpha b) <= cone alpha
            A1 = np.hstack([M[:3], (-b - cone)[:, None]])
            A2 = np.hstack([-M[:3], (b - cone)[:, None]])
            res = linprog(c, A_ub=np.vstack([A1, A2]), b_ub=np.zeros(6), A_eq=Aeq, b_eq=np.zeros(3), bounds=bounds,
                          method="highs")
        else:
            A = np.zeros((6, n + 1))
            A[:, :n] = M
            A[:3, n] = -b
            res = linprog(c, A_eq=A, b_eq=np.zeros(6), bounds=bounds, method="highs")
        out[i] = float(res.x[-1]) if res.status == 0 else 0.0
    return out


class Capability:
    """Force capability on a direction grid, looked up by the nearest grid direction."""

    def __init__(self, allocation, u_low, u_high, n_dirs: int = 400, cone: float = 0.0):
        self.exact = (np.asarray(allocation, dtype=float), np.asarray(u_low, dtype=float), np.asarray(u_high, dtype=float))
        self.cone = float(cone)
        self.dirs = sphere_directions(n_dirs)
        self.cap = force_capability(allocation, u_low, u_high, self.dirs, self.cone)

    def __call__(self, b: np.ndarray) -> np.ndarray:
        b = np.atleast_2d(b)
        b = b / np.linalg.norm(b, axis=1, keepdims=True)
        return self.cap[np.argmax(b @ self.dirs.T, axis=1)]


def _rotvec_to_rot(v: np.ndarray) -> np.ndarray:
    return quat_to_rot(quat_exp(np.atleast_2d(v)))


def choose_turns(bpath: BlendedPath, cap: Capability, nominal: Capability, *, exact=None, slow=None, need: float = 0.3,
                 n_axes: int = 60, angles_deg=(5, 10, 15, 20, 25, 30, 35, 40, 45),
                 fractions=np.linspace(0.1, 0.9, 9)) -> np.ndarray:
    """Body rotation vectors ``delta`` per leg and fraction along it, ``(n_legs, len(fractions), 3)``
    (zero where none is needed).

    What a leg asks of the thrusters: on its first half, to push along it (``+d``: speeding up
    after the corner); on its second half, what the next point asks (the corner's change of
    direction ``d_next - d``, or ``-d`` to stop at the last point or to slow down for a ``slow``
    point, :func:`slow_points`), planned ahead of it. At a
    fraction the slerped attitude needs no turn if that direction is pushable (zero torque) with
    at least ``need`` of the nominal vehicle's force; otherwise the smallest rotation that makes
    it so (among those, the one nearest the previous fraction's, so the turn varies smoothly), or
    if none within the angles does, no turn (the planner deviates by itself at the lowered
    weight). ``exact = (allocation, u_low, u_high)`` confirms a candidate with the exact LP
    (the grid lookup is approximate)."""
    P = bpath.points
    nleg = len(P) - 1
    axes = sphere_directions(n_axes)
    cands = np.array([np.zeros(3)] + [np.deg2rad(a) * ax for a in angles_deg for ax in axes])
    ang = np.linalg.norm(cands, axis=1)
    Rc = _rotvec_to_rot(cands)  # (C, 3, 3): body rotation
    fr = np.asarray(fractions, dtype=float)
    dd = np.diff(P, axis=0)
    dd /= np.linalg.norm(dd, axis=1, keepdims=True)
    out = np.zeros((nleg, len(fr), 3))
    for i in range(nleg):
        d = dd[i]
        ahead = -d if (i == nleg - 1 or (slow is not None and slow[i + 1])) else dd[i + 1] - d
        if np.linalg.norm(ahead) < 1e-6:
            ahead = -d
        ahead = ahead / np.linalg.norm(ahead)
        s0, s1 = bpath.s_points[i], bpath.s_points[i + 1]
        Rq = quat_to_rot(bpath.attitude(s0 + fr * (s1 - s0)))  # (F, 3, 3) B -> S
        prev = np.zeros(3)
        for k, R in enumerate(Rq):
            want = d if fr[k] < 0.5 else ahead
            b0 = R.T @ want
            bd = np.einsum("cji,j->ci", Rc, b0)  # body direction after each candidate turn
            score = cap(bd)
            nom = float(nominal(b0)[0])
            ok = score >= need * nom
            best = None
            if np.any(ok):
                # the grid is coarse: confirm with the exact LP, smallest turn first (then the
                # nearest to the previous fraction's)
                idx = np.flatnonzero(ok)
                order = idx[np.lexsort((np.linalg.norm(cands[idx] - prev, axis=1), ang[idx]))][:20]
                if exact is None:
                    best = order[0]
                else:  # the first of them the exact LP confirms (all 20 in one LP)
                    good = force_capability(*exact, bd[order], cap.cone) >= need * nom
                    best = order[int(np.argmax(good))] if good.any() else None
            out[i, k] = prev = cands[0 if best is None else best]
    return out


def turn_needed(b: np.ndarray, cap: Capability, nominal: Capability, *, need: float = 0.5, n_axes: int = 60,
                angles_deg=(5, 10, 15, 20, 25, 30, 40, 50, 60, 75, 90, 120, 150, 180)) -> float:
    """Smallest body rotation [rad] after which direction ``b`` (body) is pushable with at least
    ``need`` of the nominal capability (pi if none)."""
    b = np.asarray(b, dtype=float) / np.linalg.norm(b)
    want = need * float(nominal(b)[0])
    if float(cap(b)[0]) >= want:
        return 0.0
    for a, _, bd in _turns(b, angles_deg, n_axes):
        if np.any(cap(bd) >= want):
            return float(np.deg2rad(a))
    return float(np.pi)


def _turns(b: np.ndarray, angles_deg, n_axes: int):
    """For each angle [deg] in turn: the angle, the candidate body rotation vectors of that angle
    about ``n_axes`` spread axes, and body direction ``b`` in the body frame after each."""
    axes = sphere_directions(n_axes)
    for a in angles_deg:
        cands = np.deg2rad(a) * axes
        yield a, cands, np.einsum("cji,j->ci", _rotvec_to_rot(cands), b)


def departure_turn(b: np.ndarray, cap: Capability, nominal: Capability, *, exact=None, need: float = 0.3,
                   n_axes: int = 60, angles_deg=tuple(range(10, 181, 10))) -> np.ndarray | None:
    """The smallest body rotation vector after which the vehicle can push along body direction
    ``b`` with zero torque and at least ``need`` of the nominal vehicle's force there, preferring
    (at the smallest angle that allows it) a rotation after which ``-b`` is pushable too; zero if
    ``b`` is pushable already, None if no rotation up to 180 degrees makes it so.

    For a start from rest (:meth:`FlybyMPC.resume <qpmpc.flyby.FlybyMPC>`): at rest with no
    thrust the linearized dynamics show no coupling from attitude to translation, so a planner
    whose reference attitude leaves the leg's direction unpushable never turns and never leaves
    (the four-off and two-off recoveries of the campaigns crept at 4 mm/s until the time limit).
    ``exact = (allocation, u_low, u_high)`` confirms candidates with the exact LP (the grid lookup
    is approximate)."""
    b = np.asarray(b, dtype=float) / np.linalg.norm(b)
    want_p = need * float(nominal(b)[0])
    want_m = need * float(nominal(-b)[0])

    def pushable(dirs, want):
        ok = cap(dirs) >= want
        if exact is not None and np.any(ok):
            idx = np.flatnonzero(ok)
            ok = np.zeros(len(dirs), dtype=bool)
            ok[idx] = force_capability(*exact, dirs[idx], cap.cone) >= want
        return ok

    if pushable(b[None], want_p)[0]:
        return np.zeros(3)
    for _, cands, bd in _turns(b, angles_deg, n_axes):
        plus = pushable(bd, want_p)
        if not plus.any():
            continue
        both = plus.copy()
        both[plus] = pushable(-bd[plus], want_m)
        return cands[int(np.argmax(both))] if both.any() else cands[int(np.argmax(plus))]
    return None


def slow_points(bpath: BlendedPath, cap: Capability, nominal: Capability, max_turn: float = np.deg2rad(40.0)) -> np.ndarray:
    """``(n_points,)`` bool: points where what the vehicle must do there -- the corner's change of
    direction ``d_i - d_(i-1)`` (interior points) or the final stop ``-d_last`` (the last point)
    -- needs the attitude turned more than ``max_turn`` from the point's to be pushed: too far
    for the tracking to allow, so the path passes these slowly (a small turn the planner makes
    by itself, at the lowered weight)."""
    P, Q = bpath.points, bpath.quats
    n = len(P)
    d = np.diff(P, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    out = np.zeros(n, dtype=bool)
    for i in range(1, n):
        need_dir = -d[i - 1] if i == n - 1 else d[i] - d[i - 1]
        if np.linalg.norm(need_dir) < 1e-6:
            continue
        out[i] = turn_needed(quat_to_rot(Q[i]).T @ need_dir, cap, nominal) > max_turn
    return out


class TurnedPath(BlendedPath):
    """A :class:`~qpmpc.path.BlendedPath` whose attitude between the points is turned by a body
    rotation (see the module doc). Geometry and progress are the base's.

    Args:
        turns: ``(n_legs, F, 3)`` body rotation vectors at the fractions along each leg.
        slow: ``(n_points,)`` points to pass slowly (:func:`slow_points`).
        hold: arc length before each point over which the reference is the point's attitude
            (after the point the turn starts at once) [m].
        ramp_rate: body rate [rad/s] the turn may use; ramp_speed: speed [m/s] the ramp's length
            is sized for; v_slow: speed [m/s] at a slow point and over its hold.
        **base_kw: the base path's arguments.
    """

    def __init__(self, turns: np.ndarray, slow=None, *, hold: float = 0.05, ramp_rate: float = 0.08,
                 ramp_speed: float = 0.2, v_slow: float = 0.04, fractions=None, **base_kw):
        super().__init__(**base_kw)
        self.turns = np.asarray(turns, dtype=float)  # (n_legs, F, 3) at fractions
        self._fr = np.linspace(0.1, 0.9, self.turns.shape[1]) if fractions is None else np.asarray(fractions, float)
        self.hold = float(hold)
        #: the last point the vehicle has reached (set by the controller each step): after it,
        #: the leg's turn applies at once instead of ramping in with the progress (at rest at a
        #: point whose leg cannot be pushed along, the progress would wait for a turn that only
        #: the progress brings: the planner would never leave)
        self.reached = -1
        #: a turn to leave from rest (set by :meth:`FlybyMPC.resume <qpmpc.flyby.FlybyMPC>`):
        #: ``(s0, s_hold, s_end, delta)``, the body rotation ``delta`` applied on top of the
        #: reference in full up to progress ``s_hold`` and ramped out by ``s_end``; None: none
        self.departure = None
        ang = np.linalg.norm(self.turns, axis=2).max(axis=1)
        span = np.diff(self.s_points)
        self._ramp = np.clip(ang / ramp_rate * ramp_speed, 0.2, np.maximum(span / 3.0 - self.hold, 0.2))
        # the speed profile is the base's (the planner turns within its own rate limits; a turn
        # that lags its reference costs attitude error, not progress), except at a slow point:
        # there the vehicle passes at v_slow (braking to it at a_brake)
        grid = self._grid
        v = self._vlim.copy()
        self.slow = np.zeros(len(self.points), dtype=bool) if slow is None else np.asarray(slow, dtype=bool)
        for i in np.flatnonzero(self.slow):
            k = int(np.argmin(np.abs(grid - self.s_points[i])))
            v[k] = min(v[k], v_slow)
        h = np.diff(grid)
        for k in range(len(grid) - 2, -1, -1):
            v[k] = min(v[k], np.sqrt(v[k + 1] ** 2 + 2 * self.a_brake * h[k]))
        self._vlim = v

    def _weight(self, s):
        """Ramp ``w(s)`` in [0, 1] (0 within ``hold`` before a point and at it) and ``dw/ds``."""
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        seg = self.segment(s)
        a = np.where(seg <= self.reached, np.inf, s - self.s_points[seg])
        b = self.s_points[seg + 1] - s - self.hold
        r = self._ramp[seg]
        x = np.clip(np.minimum(a, b) / r, 0.0, 1.0)
        w = x * x * (3.0 - 2.0 * x)  # smoothstep
        dx = np.where((x > 0) & (x < 1), np.where(a < b, 1.0, -1.0) / r, 0.0)
        return w, 6.0 * x * (1.0 - x) * dx

    def _delta(self, s):
        """The leg's turn at ``s`` (interpolated along the fraction) and its derivative in ``s``."""
        seg, f, span = self._frac(s)
        T = self.turns[seg]  # (n, F, 3)
        fr = self._fr
        j = np.clip(np.searchsorted(fr, f) - 1, 0, len(fr) - 2)
        a = np.clip((f - fr[j]) / (fr[j + 1] - fr[j]), 0.0, 1.0)
        idx = np.arange(len(f))
        d0, d1 = T[idx, j], T[idx, j + 1]
        delta = d0 + a[:, None] * (d1 - d0)
        inside = (f > fr[0]) & (f < fr[-1])
        ddelta = np.where(inside[:, None], (d1 - d0) / ((fr[j + 1] - fr[j]) * span)[:, None], 0.0)
        return delta, ddelta

    def _after_reached(self, s) -> np.ndarray:
        """Once an interior point is reached its attitude has been held: stages at or before it
        take the departing leg's reference (else staying short of the point keeps the old
        reference, and advancing the progress past it costs the whole turn at once: the planner
        would stay at the point)."""
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        r = self.reached
        if 1 <= r <= len(self.points) - 2:
            s = np.maximum(s, self.s_points[r] + 1e-9)
        return s

    def between_weight(self, s) -> np.ndarray:
        """0 within ``hold`` of a point, ramping to 1 mid-leg (every leg): where the attitude is a
        preference (the cost lowers its weight by it)."""
        return self._weight(self._after_reached(s))[0]

    def offset_weight(self, s) -> np.ndarray:
        """How far the reference is turned at ``s`` (0 at the points, 1 mid-leg on a turned leg)."""
        w, _ = self._weight(s)
        turned = np.linalg.norm(self.turns[self.segment(s)], axis=2).max(axis=1) > 0
        return np.where(turned, w, 0.0)

    def _departure_weight(self, s):
        """The departure turn's weight at ``s`` (1 up to ``s_hold``, smoothstep to 0 at ``s_end``)
        and its derivative in ``s``; zeros without a departure turn."""
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        if self.departure is None:
            return np.zeros(len(s)), np.zeros(len(s))
        _, s_hold, s_end, _ = self.departure
        r = max(s_end - s_hold, 1e-9)
        x = np.clip((s_end - s) / r, 0.0, 1.0)
        dx = np.where((x > 0) & (x < 1), -1.0 / r, 0.0)
        return x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x) * dx

    def attitude(self, s) -> np.ndarray:
        s = self._after_reached(s)
        base = super().attitude(s)
        w, _ = self._weight(s)
        delta, _ = self._delta(s)
        q = quat_mul(base, quat_exp(w[:, None] * delta))
        if self.departure is not None:
            wd, _ = self._departure_weight(s)
            q = quat_mul(q, quat_exp(wd[:, None] * np.asarray(self.departure[3], dtype=float)[None]))
        return q

    def attitude_rate(self, s, v) -> np.ndarray:
        s = self._after_reached(s)
        w, dw = self._weight(s)
        delta, dd = self._delta(s)
        base = super().attitude_rate(s, v)
        vv = np.asarray(v, dtype=float)
        rate = _offset_rate(base, w, dw, delta, dd, vv)
        if self.departure is not None:  # the departure turn on top, the same way
            wd, dwd = self._departure_weight(s)
            dep = np.broadcast_to(np.asarray(self.departure[3], dtype=float), delta.shape)
            rate = _offset_rate(rate, wd, dwd, dep, np.zeros_like(dep), vv)
        return rate


def _offset_rate(base, w, dw, delta, ddelta, v):
    """Body rate of ``q_a (x) Exp(w delta)`` given ``q_a``'s body rate ``base``, with ``w``,
    ``delta`` functions of progress (``dw``, ``ddelta`` their derivatives) moving at speed ``v``:
    ``R_b^T base + d(w delta)/dt`` (the small-angle rate of the offset; the turns here are tens of
    degrees)."""
    Rb = quat_to_rot(quat_exp(w[:, None] * delta))
    return np.einsum("nji,nj->ni", Rb, base) + (delta * dw[:, None] + w[:, None] * ddelta) * v[:, None]
