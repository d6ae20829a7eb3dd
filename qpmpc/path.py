r"""Flyby mode's arc-length path: straight legs joined by small circular blends.

Why blends rather than a spline: the inspection points are joined by straight legs in the
operator's plan (and the keep-in tube is built around them), so the path stays *on* the
polyline everywhere except within a few centimetres of each corner, where a circular arc
tangent to both legs makes the tangent continuous (the contouring linearization needs a tangent
that does not jump). Each blend's radius is chosen so that it cuts the corner by at most
``max_cut`` (one number, or one per point) and uses at most a quarter of either adjacent leg.
A spline would wander off the legs between the points, costing lateral deviation everywhere.
Where a leg comes near a keep-out (``keepouts``, ``clearance``) the path is bent round it
(:meth:`BlendedPath._make_bend`); there ``s`` is not arc length (:meth:`BlendedPath.stretch`).

Along the path ``s`` in ``[0, L]`` [m]:

* ``position(s)``, ``tangent(s)`` (unit), ``curvature(s)``;
* ``attitude(s)``: slerp between consecutive inspection attitudes, with the corner's arc-midpoint
  as the parameter of each interior point;
* ``radius(s)``: the keep-in radius, linear between the points;
* ``speed_limit(s)``: the largest progress speed the vehicle can hold there: the per-component
  velocity box along the tangent, an optional cruise speed ``v_cruise`` (an even speed costs the
  least impulse for a given time), the lateral acceleration on the blends, and the braking
  distance to every slower place ahead (including rest at the end), all from ``a_brake``, and
  an optional ``end_box``: ``(distances, limits)``, a velocity box per component [m/s] at each
  distance [m] short of the end (interpolated; none beyond the last distance), which caps the
  progress speed as the velocity box does (``FlybyMPC.set_stop_speeds``).

Boundary effects: queries are clipped to ``[0, L]``; beyond ``L`` the path does not extend.
"""

from __future__ import annotations

import numpy as np

from .rotation import quat_error, quat_exp, quat_mul

#: the bend round the keep-outs (``keepouts``, ``clearance``): computed on a grid this fine in s [m]
PATH_BEND_GRID_M = 0.02
#: ... and smoothed along s with a Gaussian of this standard deviation [m] (about the linger
#: bend's 1 s at the flyby's 0.27 m/s cruise)
PATH_BEND_SIGMA_M = 0.3


class BlendedPath:
    def __init__(self, points: np.ndarray, quats: np.ndarray, radii: np.ndarray, *, max_cut: float = 0.03,
                 v_max: float = 0.3, w_max: float = 0.15, a_brake: float = 0.07, a_lat: float = 0.05,
                 speed_factor: float = 0.95, rate_factor: float = 0.8, v_cruise: float = np.inf,
                 a_accel: float | None = None, v_start: float = 0.03, ds: float = 0.01, end_box=None,
                 keepouts=None, clearance: float = 0.0):
        P = np.asarray(points, dtype=float)
        self.points = P
        self.quats = np.asarray(quats, dtype=float)
        self.radii = np.asarray(radii, dtype=float)
        # the cut allowed at each point (a scalar: the same everywhere)
        cuts = np.broadcast_to(np.asarray(max_cut, dtype=float), (len(P),)).copy()
        d = np.diff(P, axis=0)
        L = np.linalg.norm(d, axis=1)
        u = d / L[:, None]
        nseg = len(L)
        # corner blends: tangent length tl_i and radius rho_i at interior point i
        tl = np.zeros(len(P))
        rho = np.zeros(len(P))
        theta = np.zeros(len(P))
        for i in range(1, nseg):
            c = float(np.clip(u[i - 1] @ u[i], -1.0, 1.0))
            th = np.arccos(c)
            theta[i] = th
            if th < 1e-6:
                continue
            # cut = rho (1/cos(th/2) - 1), tangent length = rho tan(th/2)
            r_cut = cuts[i] / (1.0 / np.cos(th / 2) - 1.0)
            r_len = 0.25 * min(L[i - 1], L[i]) / np.tan(th / 2)
            rho[i] = min(r_cut, r_len)
            tl[i] = rho[i] * np.tan(th / 2)
        # pieces: (kind, s0, length, data)
        pieces = []
        s = 0.0
        s_at_point = [0.0]
        for i in range(nseg):
            a = P[i] + u[i] * tl[i]
            b = P[i + 1] - u[i] * tl[i + 1]
            ll = float(np.linalg.norm(b - a))
            pieces.append(("line", s, ll, (a, u[i])))
            s += ll
            if i + 1 < nseg and rho[i + 1] > 0:
                t0 = u[i]
                n0 = u[i + 1] - (u[i + 1] @ t0) * t0
                n0 /= np.linalg.norm(n0)
                arc = rho[i + 1] * theta[i + 1]
                pieces.append(("arc", s, arc, (b, t0, n0, rho[i + 1])))
                s_at_point.append(s + 0.5 * arc)
                s += arc
            elif i + 1 < nseg:
                s_at_point.append(s)
        s_at_point.append(s)
        self.length = s
        self.pieces = pieces
        self.s_points = np.array(s_at_point)
        self.blend_radius = rho
        self.turn_angle = theta
        self._starts = np.array([p[1] for p in pieces])
        # rotation vectors between consecutive attitudes
        self._rot = np.array([quat_error(self.quats[i + 1], self.quats[i]) for i in range(nseg)])
        # the bend round the keep-outs (before the speed limit, which sees its curvature)
        self._bend = None
        self.bend_clearance = float(clearance) if keepouts is not None and len(keepouts) else 0.0
        if self.bend_clearance > 0.0:
            from .geometry import segment_distance_lower_bound

            # the blends cut the corners by up to max_cut: the legs' bound is judged with it
            near = segment_distance_lower_bound(P[:-1], P[1:], keepouts) < self.bend_clearance + float(cuts.max())
            if near.any():
                self._bend = self._make_bend(keepouts, self.bend_clearance, near)
        # speed limit on a fine grid
        self.ds = ds
        grid = np.linspace(0.0, s, max(int(np.ceil(s / ds)) + 1, 2))
        t = self.tangent(grid)
        tmax = np.max(np.abs(t), axis=1)
        cap = np.minimum(speed_factor * v_max / tmax, v_cruise)
        if end_box is not None:
            d_end, b_end = end_box
            cap = np.minimum(cap, speed_factor * np.interp(s - grid, d_end, b_end, right=np.inf) / tmax)
        kappa = self.curvature(grid)
        with np.errstate(divide="ignore"):
            cap = np.minimum(cap, np.where(kappa > 0, np.sqrt(a_lat / np.maximum(kappa, 1e-12)), np.inf))
        # attitude rate: |d theta / ds| * v <= rate_factor * w_max (per component, approx by norm)
        seg = self.segment(grid)
        span = np.diff(self.s_points)[seg]
        drate = np.max(np.abs(self._rot[seg]), axis=1) / span
        cap = np.minimum(cap, np.where(drate > 0, rate_factor * w_max / np.maximum(drate, 1e-12), np.inf))
        # on a bend s is not arc length: the vehicle moves |dp/ds| times the progress speed
        cap = cap / self.stretch(grid)
        # braking: backward pass, and rest at the end
        v = cap.copy()
        v[-1] = 0.0
        h = np.diff(grid)
        for k in range(len(grid) - 2, -1, -1):
            v[k] = min(v[k], np.sqrt(v[k + 1] ** 2 + 2 * a_brake * h[k]))
        # forward pass from a small start speed: speeding up gently keeps the thrusters off
        # their limits (saturated phases are where OSQP needs the most iterations)
        if a_accel is not None:
            v[0] = min(v[0], v_start)
            for k in range(1, len(grid)):
                v[k] = min(v[k], np.sqrt(v[k - 1] ** 2 + 2 * a_accel * h[k - 1]))
        self._grid = grid
        self._vlim = v
        self.a_brake = a_brake

    def _make_bend(self, keepouts, clearance: float, near_legs: np.ndarray):
        """The path's moves round the keep-outs on a grid in s: ``(s, move, dmove/ds, d2move/ds2)``,
        or None when nothing moves; only the legs in ``near_legs`` (their distance bound below
        the clearance plus the blends' cut) are searched. As linger's reference (:func:`qpmpc.reference.bend_round_keepouts`),
        in s instead of time: each grid position gets the move that takes it ``clearance`` out of
        every keep-out, turned across the tangent, faded to zero over ``BEND_POINT_RAMP_M`` of s
        next to every inspection point (the path passes through them), dilated (each grid point
        takes the largest move within the kernel's reach), smoothed along s
        (``PATH_BEND_SIGMA_M``) and projected out again, faded the same way."""
        from .geometry import push_out_of_keepouts
        from .reference import BEND_POINT_RAMP_M, across_direction

        L = self.length
        sg = np.linspace(0.0, L, max(int(np.ceil(L / PATH_BEND_GRID_M)) + 1, 2))
        p0, t0, _ = self._eval_plain(sg)
        d = np.zeros_like(p0)
        on = near_legs[self.segment(sg)]           # grid points of legs that can come that near
        d[on] = push_out_of_keepouts(p0[on], keepouts, clearance) - p0[on]
        if not d.any():
            return None
        d = across_direction(d, t0)
        gap = np.min(np.abs(sg[:, None] - self.s_points[None, :]), axis=1)
        fade = np.clip(gap / BEND_POINT_RAMP_M, 0.0, 1.0)[:, None]
        d = d * fade
        h = float(sg[1] - sg[0])
        r = max(int(round(3.0 * PATH_BEND_SIGMA_M / h)), 1)
        k = np.arange(-r, r + 1) * h
        w = np.exp(-0.5 * (k / PATH_BEND_SIGMA_M) ** 2)
        w /= w.sum()
        # dilated first (each point takes the largest move within the kernel's reach), so that
        # the smoothed moves clear by themselves and the projection after them seldom acts (where
        # it does, the path has a kink: 8 degrees on the binding corridor without the dilation)
        nrm = np.linalg.norm(d, axis=1)
        win = np.lib.stride_tricks.sliding_window_view(np.pad(nrm, r), 2 * r + 1)
        pick = np.clip(np.arange(len(d)) - r + np.argmax(win, axis=1), 0, len(d) - 1)
        d = d[pick]
        sm = np.stack([np.convolve(d[:, i], w, mode="same") for i in range(3)], axis=1)
        moved = np.any(sm != 0.0, axis=1)[:, None]
        fin = np.where(moved, fade * (push_out_of_keepouts(p0 + sm, keepouts, clearance) - p0), 0.0)
        dd = np.gradient(fin, sg, axis=0)
        return sg, fin, dd, np.gradient(dd, sg, axis=0)

    def stretch(self, s) -> np.ndarray:
        """``|dp/ds|`` at ``s``: 1 on the plain path (arc length), above 1 where it is bent (the
        speed limit is the vehicle's speed divided by it)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if self._bend is None:
            return np.ones(len(s))
        sg, _, DD, _ = self._bend
        sc = np.clip(s, 0.0, self.length)
        _, tan, _ = self._eval_plain(sc)
        dmv = np.stack([np.interp(sc, sg, DD[:, i]) for i in range(3)], axis=1)
        return np.linalg.norm(tan + dmv, axis=1)

    @property
    def bent(self) -> bool:
        """True when the path is moved round a keep-out somewhere (see :meth:`_make_bend`)."""
        return self._bend is not None

    # ---- queries (vectorized over s) ---------------------------------------------------------
    def _piece(self, s: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.pieces) - 1)

    def _eval(self, s: np.ndarray):
        """Position, unit tangent and curvature at ``s``, the bend round the keep-outs included
        (its curvature added as ``|d2move/ds2|``, which the speed limit's lateral acceleration
        then sees)."""
        pos, tan, kap = self._eval_plain(s)
        if self._bend is None:
            return pos, tan, kap
        sg, D, DD, DDD = self._bend
        sc = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        mv = np.stack([np.interp(sc, sg, D[:, i]) for i in range(3)], axis=1)
        dmv = np.stack([np.interp(sc, sg, DD[:, i]) for i in range(3)], axis=1)
        ddmv = np.stack([np.interp(sc, sg, DDD[:, i]) for i in range(3)], axis=1)
        tan = tan + dmv
        tan /= np.linalg.norm(tan, axis=1, keepdims=True)
        return pos + mv, tan, kap + np.linalg.norm(ddmv, axis=1)

    def _eval_plain(self, s: np.ndarray):
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        idx = self._piece(s)
        pos = np.empty((len(s), 3))
        tan = np.empty((len(s), 3))
        kap = np.zeros(len(s))
        for j in np.unique(idx):
            kind, s0, ll, dat = self.pieces[j]
            m = idx == j
            sig = np.clip(s[m] - s0, 0.0, ll)
            if kind == "line":
                a, t0 = dat
                pos[m] = a + sig[:, None] * t0
                tan[m] = t0
            else:
                b, t0, n0, r = dat
                ang = (sig / r)[:, None]
                pos[m] = b + r * np.sin(ang) * t0 + r * (1 - np.cos(ang)) * n0
                tan[m] = np.cos(ang) * t0 + np.sin(ang) * n0
                kap[m] = 1.0 / r
        return pos, tan, kap

    def position(self, s) -> np.ndarray:
        return self._eval(s)[0]

    def tangent(self, s) -> np.ndarray:
        return self._eval(s)[1]

    def curvature(self, s) -> np.ndarray:
        return self._eval(s)[2]

    def segment(self, s) -> np.ndarray:
        """Index of the leg (between inspection points ``i`` and ``i + 1``) that ``s`` belongs to."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        return np.clip(np.searchsorted(self.s_points, s, side="right") - 1, 0, len(self.points) - 2)

    def _frac(self, s):
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.length)
        seg = self.segment(s)
        span = self.s_points[seg + 1] - self.s_points[seg]
        return seg, (s - self.s_points[seg]) / span, span

    def attitude(self, s) -> np.ndarray:
        """Reference attitude (B -> S, scalar last) at ``s``: slerp between the points."""
        seg, f, _ = self._frac(s)
        return quat_mul(self.quats[seg], quat_exp(f[:, None] * self._rot[seg]))

    def attitude_rate(self, s, v) -> np.ndarray:
        """Body rate [rad/s] of the reference attitude when moving at progress speed ``v``."""
        seg, _, span = self._frac(s)
        return self._rot[seg] * (np.asarray(v, dtype=float) / span)[:, None]

    def radius(self, s) -> np.ndarray:
        seg, f, _ = self._frac(s)
        return (1 - f) * self.radii[seg] + f * self.radii[seg + 1]

    def speed_limit(self, s) -> np.ndarray:
        """Largest progress speed [m/s] at ``s`` (see the module docstring)."""
        return np.interp(np.atleast_1d(np.asarray(s, dtype=float)), self._grid, self._vlim)
