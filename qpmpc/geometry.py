r"""Convex, conservative linear constraints from the planner's geometry.

* Keep-out: an ellipsoid ``E = {p : (p - c)^T P (p - c) <= 1}`` becomes, for a predicted
  position ``pbar``, the tangent half-space at a boundary point ``p*`` (nearly) nearest ``pbar``:

  .. math:: n^T (p - p^*) \ge \mathrm{margin}\,|n|, \qquad n = P (p^* - c).

  ``E`` is convex and lies in ``{n^T (p - p*) <= 0}``, so any ``p`` satisfying the row is outside
  ``E`` by at least ``margin`` along ``n``. This holds for *any* boundary point with its true
  normal; nearness only decides how conservative the row is. :func:`keepout_halfspaces` therefore
  takes a fixed number of Newton steps towards the nearest point (within 1e-6 m of the exact
  distance for aspect ratios up to 10, see :data:`KEEPOUT_NEWTON_STEPS`), then puts the point
  exactly on the boundary (radial rescale) and uses the true normal there.
  :func:`nearest_boundary_points` is the exact (converged) nearest point. If ``pbar`` is inside
  ``E`` (a bad prediction) the boundary point on the ray from ``c`` through ``pbar`` is used
  instead (still a tangent plane).

* Keep-in: around a segment ``a -> b`` with unit axis ``t`` and normals ``e1, e2``, the regular
  m-gon inscribed in the circle of radius ``r``:

  .. math:: d_j^T (p - a) \le r \cos(\pi/m), \quad d_j = \cos(2\pi j/m) e_1 + \sin(2\pi j/m) e_2

  Every point satisfying all ``m`` rows is within ``r`` of the segment's line (the polygon is
  inside the circle), so the rows are a restriction of the tube, never a relaxation.

Everything is vectorized over stages and ellipsoids (the arrays are tiny, so the cost is the
number of numpy calls, not their size).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .station import Ellipsoid

_add = np.add.reduce
_min = np.minimum.reduce

#: Newton steps on the secular equation in :func:`keepout_halfspaces` (the first, from
#: ``lambda = 0``, costs little). Four leave up to ~1e-4 m of extra conservativeness near the rim
#: of a flat ellipsoid (aspect 10); five bring the worst case seen to ~1e-8 m.
KEEPOUT_NEWTON_STEPS = 5

# rows of EllipsoidSet._pack (one column per ellipsoid)
_C, _R, _A2, _IA2, _CL = slice(0, 3), slice(3, 12), slice(12, 15), slice(15, 18), slice(18, 21)


@dataclass(frozen=True)
class EllipsoidSet:
    """A stack of ellipsoids in principal form, for vectorized queries.

    Attributes:
        centers: ``(K, 3)`` [m]; rotations: ``(K, 3, 3)`` local -> S; semi_axes: ``(K, 3)`` [m].

    The arrays are treated as immutable: derived per-ellipsoid data is computed once here, and
    :func:`keepout_halfspaces` keeps its last gather of it (keyed by the row indices' contents).
    """

    centers: np.ndarray
    rotations: np.ndarray
    semi_axes: np.ndarray

    def __post_init__(self):
        c = np.asarray(self.centers, dtype=float).reshape(-1, 3)
        R = np.asarray(self.rotations, dtype=float).reshape(-1, 3, 3)
        a = np.asarray(self.semi_axes, dtype=float).reshape(-1, 3)
        E = len(c)
        a2 = a * a
        # (21, E): centre, rotation (row-major), a^2, 1/a^2 and the centre in the local frame R^T c
        c_local = np.einsum("ki,kij->kj", c, R)
        pack = np.ascontiguousarray(np.hstack([c, R.reshape(E, 9), a2, 1.0 / a2, c_local]).T)
        object.__setattr__(self, "_pack", pack)
        # the last keep-out gather (the MPC asks for the same ellipsoids step after step)
        object.__setattr__(self, "_last_gather", [None])
        # level(): local coordinates scaled by the semi-axes, z = (p - c) @ (R / a)
        object.__setattr__(self, "_scaled_rot", R / a[:, None, :])

    @classmethod
    def from_ellipsoids(cls, ellipsoids: list[Ellipsoid] | tuple[Ellipsoid, ...]) -> EllipsoidSet:
        if len(ellipsoids) == 0:
            return cls(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.ones((0, 3)))
        return cls(
            np.array([e.center for e in ellipsoids]),
            np.array([e.rotation for e in ellipsoids]),
            np.array([e.semi_axes for e in ellipsoids]),
        )

    def __len__(self) -> int:
        return len(self.centers)

    @property
    def bounding_radius(self) -> np.ndarray:
        """Largest semi-axis of each ellipsoid [m]."""
        return self.semi_axes.max(axis=1)

    def level(self, p: np.ndarray) -> np.ndarray:
        """``(p - c)^T P (p - c)`` for points ``(M, 3)`` against every ellipsoid: ``(M, K)``."""
        p = np.asarray(p, dtype=float)
        z = np.matmul(p[None, :, :] - self.centers[:, None, :], self._scaled_rot)    # (K, M, 3)
        z *= z
        return _add(z, axis=2).T

    def subset(self, idx: np.ndarray) -> EllipsoidSet:
        return EllipsoidSet(self.centers[idx], self.rotations[idx], self.semi_axes[idx])


def nearest_boundary_points(p: np.ndarray, centers: np.ndarray, rotations: np.ndarray, semi_axes: np.ndarray,
                            iters: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest boundary point of each ellipsoid to each query point (paired, vectorized, exact).

    Args:
        p: ``(M, 3)`` query points in S [m]; centers, rotations, semi_axes: ``(M, ...)`` the
            ellipsoid paired with each point.

    Returns:
        ``(p_star, normal, inside)``: boundary points ``(M, 3)``, outward normals
        ``P (p* - c)`` ``(M, 3)`` (not normalized), and a bool mask of queries that were inside.

    For ``y = R^T (p - c)`` outside, ``y*_i = y_i a_i^2 / (a_i^2 + lam)`` with ``lam >= 0`` the root
    of ``S(lam) = sum_i (a_i y_i / (a_i^2 + lam))^2 = 1``. Newton's method runs on
    ``S^(-1/2) - 1``, which is exactly linear for a sphere and nearly so otherwise (one step from
    ``lam = 0`` is already good far away), until the step is below ``1e-12 (1 + lam)``.
    """
    y = np.einsum("mi,mij->mj", p - centers, rotations)
    a2 = semi_axes**2
    lvl = np.sum(y * y / a2, axis=1)
    inside = lvl <= 1.0
    lam = np.zeros(len(p))
    out = ~inside
    if np.any(out):
        ao = a2[out]
        b2 = ao * y[out] ** 2
        lo = np.zeros(len(ao))
        for _ in range(iters):
            den = ao + lo[:, None]
            w = b2 / (den * den)
            S = w.sum(axis=1)
            step = S * (np.sqrt(S) - 1.0) / (w / den).sum(axis=1)
            lo = np.maximum(lo + step, 0.0)
            if np.all(np.abs(step) <= 1e-12 * (1.0 + lo)):
                break
        lam[out] = lo
    ys = y * a2 / (a2 + lam[:, None])
    if np.any(inside):
        # radial projection onto the boundary for points inside (or at the centre)
        s = np.sqrt(np.maximum(lvl[inside], 1e-300))
        yi = y[inside]
        zero = s < 1e-12
        yi = np.where(zero[:, None], np.array([0.0, 0.0, 1.0]) * semi_axes[inside], yi / np.where(zero, 1.0, s)[:, None])
        ys[inside] = yi
    p_star = centers + np.einsum("mij,mj->mi", rotations, ys)
    normal = np.einsum("mij,mj->mi", rotations, ys / a2)
    return p_star, normal, inside


def keepout_halfspaces(p: np.ndarray, ell: EllipsoidSet, idx: np.ndarray, margin: float):
    """Tangent half-spaces ``G p >= h`` for stage positions and chosen ellipsoids.

    Args:
        p: ``(N, 3)`` predicted positions [m].
        idx: ``(N, K)`` ellipsoid index per stage and row, ``-1`` where the row is unused.
        margin: distance the plan must keep outside each ellipsoid [m].

    Returns:
        ``(G, h, active, inside)``: unit normals ``(N, K, 3)``, offsets ``(N, K)`` [m] (row:
        ``G[k, j] @ p_k >= h[k, j]``), a mask of rows in use, and a mask of rows whose predicted
        position was inside the ellipsoid.

    Every row is the tangent plane at a point exactly on the boundary (to rounding) with the true
    normal there, so it is safe whatever the point. The point is the nearest one up to
    :data:`KEEPOUT_NEWTON_STEPS` Newton steps (a fixed count, no convergence test): the row's
    distance from ``p`` is within 1e-6 m of the exact distance for points at least 1e-3 m
    outside ellipsoids of aspect ratio up to 10. Inside points get the radial projection.

    The whole ``(N, K)`` grid is computed at once, in a ``(3, N K)`` layout (components first;
    unused rows on ellipsoid 0, zeroed afterwards).
    """
    p = np.asarray(p, dtype=float)
    idx = np.asarray(idx)
    N, K = idx.shape
    M = N * K
    active = idx >= 0
    if M == 0:
        return np.zeros((N, K, 3)), np.zeros((N, K)), active, np.zeros((N, K), dtype=bool)
    key = (idx.shape, idx.dtype.str, idx.tobytes())
    last = ell._last_gather[0]
    if last is not None and last[0] == key:
        _, partial, g = last
    else:
        e = idx.reshape(M)
        partial = e.min() < 0
        if partial:
            if not active.any():
                return np.zeros((N, K, 3)), np.zeros((N, K)), active, np.zeros((N, K), dtype=bool)
            e = np.maximum(e, 0)
        g = ell._pack.take(e, axis=1)                   # the rows' ellipsoid data, one column each
        g.flags.writeable = False
        ell._last_gather[0] = (key, partial, g)
    R, a2, ia2 = g[_R].reshape(3, 3, M), g[_A2], g[_IA2]
    # local coordinates y = R^T (p - c), one column per row
    y = np.repeat(p.T, K, axis=1)
    y -= g[_C]
    y = np.einsum("im,ijm->jm", y, R)
    # level and the first Newton step's slope at lam = 0: t = y^2 / a^2, sums of t and t / a^2
    buf = np.empty((2, 3, M))
    t = buf[0]
    np.multiply(y, y, out=t)
    t *= ia2
    np.multiply(t, ia2, out=buf[1])
    SU = _add(buf, axis=1)
    S = SU[0]                                            # the level
    b = np.sqrt(t)
    b *= a2                                              # b_i = a_i |y_i|
    lowest = _min(S)
    any_inside = lowest <= 1.0
    if any_inside:
        inside = S <= 1.0
        if lowest < 1e-24:                               # the centre itself: the +z semi-axis point
            centre = S < 1e-24
            y[:, centre] = 0.0
            y[2, centre] = np.sqrt(a2[2, centre])
            SU[1, centre] = 1.0                          # any slope: the row's first step is dropped
    else:
        inside = np.zeros(M, dtype=bool)
    # Newton on S(lam)^(-1/2) = 1, S = sum_i (b_i / (a_i^2 + lam))^2, -S'/2 = sum_i b_i^2 / (a_i^2 + lam)^3;
    # the state is den = a^2 + lam. The first step is from lam = 0, where the terms are t.
    step = np.sqrt(S)
    step -= 1.0
    step *= S
    step /= SU[1]
    if any_inside:
        # inside rows: iterate from lam = 0 on a stand-in outside point (y_i = a_i, level 3) and
        # drop its lambda after
        np.copyto(step, 0.0, where=inside)
        np.copyto(b, a2, where=inside)
    den = a2 + step
    w, wq = buf[0], buf[1]
    for _ in range(KEEPOUT_NEWTON_STEPS - 1):
        np.divide(b, den, out=w)
        w *= w
        np.divide(w, den, out=wq)
        SU = _add(buf, axis=1)
        S = SU[0]
        step = np.sqrt(S)
        step -= 1.0
        step *= S
        step /= SU[1]
        den += step
    if any_inside:
        np.copyto(den, a2, where=inside)                 # lam = 0: radial projection below
    # y* = a^2 m with m = y / den, the (unnormalized) normal there; its level is sum a^2 m^2.
    # The boundary point is y* / sqrt(level) (exactly on the boundary, same normal direction), so
    # with n = R m / |m| and p* = c + R y* / sqrt(level):  n . p* = (m . R^T c + sqrt(level)) / |m|.
    m = np.divide(y, den, out=y)
    fin = np.empty((3, 3, M))
    np.multiply(m, g[_CL], out=fin[0])
    np.multiply(m, m, out=fin[1])
    np.multiply(fin[1], a2, out=fin[2])
    fin = _add(fin, axis=1)                              # m . R^T c, |m|^2, level of y*
    inv = np.sqrt(fin[1])
    np.divide(1.0, inv, out=inv)
    h = np.sqrt(fin[2])
    h += fin[0]
    h *= inv
    h += margin
    Gm = np.einsum("jm,ijm->im", m, R)
    Gm *= inv
    G = np.ascontiguousarray(Gm.T).reshape(N, K, 3)
    h = h.reshape(N, K)
    inside = inside.reshape(N, K)
    if partial:
        off = ~active
        G[off] = 0.0
        h[off] = 0.0
        inside &= active
    return G, h, active, inside


def select_keepouts(p: np.ndarray, ell: EllipsoidSet, k_max: int, reach: float) -> np.ndarray:
    """For each stage position, the indices of the ``k_max`` nearest ellipsoids within ``reach``.

    A cheap conservative bound (the centre distance minus the largest semi-axis never exceeds
    the true distance) discards the far ones; the survivors are ranked by their exact distance,
    so no ellipsoid within ``reach`` is missed when there are at most ``k_max`` of them. Returns
    ``(N, k_max)`` with ``-1`` for unused rows.
    """
    N = len(p)
    out = -np.ones((N, k_max), dtype=int)
    if len(ell) == 0 or k_max == 0:
        return out
    # cheap conservative bound first; the exact distance only ranks the survivors
    d = np.linalg.norm(p[:, None, :] - ell.centers[None], axis=-1) - ell.bounding_radius[None]
    for k in range(N):
        cand = np.nonzero(d[k] <= reach)[0]
        if cand.size == 0:
            continue
        ps, _, inside = nearest_boundary_points(np.repeat(p[k][None], cand.size, 0), ell.centers[cand],
                                                ell.rotations[cand], ell.semi_axes[cand])
        true = np.where(inside, 0.0, np.linalg.norm(ps - p[k], axis=1))
        keep = cand[np.argsort(true)][: k_max]
        keep = keep[np.sort(true)[: k_max] <= reach]
        out[k, : keep.size] = keep
    return out


def tube_directions(axis: np.ndarray, m: int) -> np.ndarray:
    """The ``m`` unit directions ``d_j`` orthogonal to ``axis``, shape ``(m, 3)``."""
    t = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(t, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(t, e1)
    ang = 2.0 * np.pi * np.arange(m) / m
    return np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2


@dataclass(frozen=True)
class Polyline:
    """The inspection path: points ``(P, 3)`` and keep-in radii ``(P,)`` at them.

    The arrays are treated as immutable: per-segment data (and the tube's directions, per ``m``)
    is computed once.
    """

    points: np.ndarray
    radii: np.ndarray

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=float)
        seg = np.diff(pts, axis=0)                                  # b - a per segment
        radii = np.asarray(self.radii, dtype=float)
        lengths = np.linalg.norm(seg, axis=1)
        object.__setattr__(self, "_lengths", lengths)
        object.__setattr__(self, "_starts", pts[:-1])
        object.__setattr__(self, "_seg", seg)
        object.__setattr__(self, "_seg_sq", np.einsum("ni,ni->n", seg, seg))
        with np.errstate(divide="ignore", invalid="ignore"):
            object.__setattr__(self, "_slope", np.abs(radii[1:] - radii[:-1]) / lengths)
        object.__setattr__(self, "_dirs_cache", {})
        object.__setattr__(self, "_tube_cache", {})

    def directions(self, seg: int, m: int) -> np.ndarray:
        """The tube's ``m`` normal directions around segment ``seg`` (cached)."""
        key = (int(seg), int(m))
        d = self._dirs_cache.get(key)
        if d is None:
            d = tube_directions(self.points[seg + 1] - self.points[seg], m)
            self._dirs_cache[key] = d
        return d

    def tube(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """Every segment's ``m`` directions ``(S, m, 3)`` and ``d_j . a`` ``(S, m)`` (cached)."""
        t = self._tube_cache.get(int(m))
        if t is None:
            S = self.n_segments
            dirs = np.empty((S, m, 3))
            off = np.empty((S, m))
            for s in range(S):
                dirs[s] = self.directions(s, m)
                off[s] = dirs[s] @ self.points[s]
            t = (dirs, off)
            self._tube_cache[int(m)] = t
        return t

    @property
    def n_segments(self) -> int:
        return len(self.points) - 1

    @property
    def lengths(self) -> np.ndarray:
        return self._lengths

    @property
    def cumulative(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(self._lengths)])

    def _fraction(self, p: np.ndarray, seg: np.ndarray):
        """Start, axis and clipped fraction of ``p`` along segment ``seg``."""
        a = self._starts.take(seg, axis=0)
        d = self._seg.take(seg, axis=0)
        tau = np.einsum("ni,ni->n", p - a, d) / self._seg_sq.take(seg)
        return a, d, np.minimum(np.maximum(tau, 0.0), 1.0)        # == np.clip(tau, 0, 1)

    def project(self, p: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fraction along segment ``seg`` (clipped to [0, 1]) and distance of ``p`` to it."""
        a, d, tau = self._fraction(p, seg)
        v = p - (a + tau[:, None] * d)
        return tau, np.sqrt(_add(v * v, axis=1))

    def distance(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For points ``(M, 3)``: distance to the polyline, nearest segment, fraction on it.

        All segments at once; ties go to the first segment, as do points no segment is finite for.
        """
        p = np.asarray(p, dtype=float)
        M, S = len(p), self.n_segments
        if S == 0:
            return np.full(M, np.inf), np.zeros(M, dtype=int), np.zeros(M)
        a, d = self._starts, self._seg
        tau = np.einsum("msi,si->ms", p[:, None, :] - a, d) / self._seg_sq
        tau = np.minimum(np.maximum(tau, 0.0), 1.0)
        v = p[:, None, :] - (a + tau[..., None] * d)
        dist = np.fmin(np.sqrt(_add(v * v, axis=2)), np.inf)       # NaN never wins
        bseg = np.argmin(dist, axis=1)
        rows = np.arange(M)
        best = dist[rows, bseg]
        btau = np.where(best < np.inf, tau[rows, bseg], 0.0)
        return best, bseg, btau

    def radius_at(self, seg: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return (1.0 - tau) * self.radii[seg] + tau * self.radii[seg + 1]


def tube_rows(p: np.ndarray, seg: np.ndarray, path: Polyline, m: int, shrink: float = 0.0):
    """Inscribed m-gon rows ``D p <= e`` around segment ``seg[k]`` for each stage position.

    The radius is the keep-in radius at the projection of ``p`` on the segment, less ``shrink``
    (a guard for motion between knots, and for a radius that changes along the segment).

    Returns:
        ``(D, e)``: ``(N, m, 3)`` unit directions and ``(N, m)`` offsets [m].
    """
    seg = np.asarray(seg)
    _, _, tau = path._fraction(p, seg)
    r = path.radius_at(seg, tau) - shrink
    r = r - path._slope.take(seg) * 0.5   # the radius may shrink by up to this within 0.5 m of the projection
    dirs, off = path.tube(m)
    e = off.take(seg, axis=0)
    e += (r * np.cos(np.pi / m))[:, None]
    return dirs.take(seg, axis=0), e
