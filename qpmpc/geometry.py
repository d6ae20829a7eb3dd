r"""Convex, conservative linear constraints from the planner's geometry.

* Keep-out: an ellipsoid ``E = {p : (p - c)^T P (p - c) <= 1}`` becomes, for a predicted
  position ``pbar``, the tangent half-space at a boundary point ``p*`` (nearly) nearest ``pbar``:

  .. math:: n^T (p - p^*) \ge \mathrm{margin}\,|n|, \qquad n = P (p^* - c).

  ``E`` is convex and lies in ``{n^T (p - p*) <= 0}``, so any ``p`` satisfying the row is outside
  ``E`` by at least ``margin`` along ``n``. This holds for *any* boundary point with its true
  normal; nearness only decides how conservative the row is. :func:`keepout_halfspaces` therefore
  iterates Newton's method towards the nearest point until the step is below
  :data:`KEEPOUT_NEWTON_TOL` (at most :data:`KEEPOUT_NEWTON_MAX` steps; the row's distance is then
  within 1e-6 m of the exact one, tested up to aspect ratio 100), then puts the point exactly on
  the boundary (radial rescale) and uses the true normal there.
  :func:`nearest_boundary_points` is the exact (converged) nearest point. If ``pbar`` is inside
  ``E`` (a bad prediction) the boundary point on the ray from ``c`` through ``pbar`` is used
  instead (still a tangent plane).

* Keep-in: the tube of the contract is the union over segments ``a -> b`` of the points whose
  distance to the (clamped) segment is at most the radius interpolated at the clamped
  projection, so past an end it is the ball of the end radius. Each stage gets the rows of one
  segment (axis ``t``, normals ``d_j``), valid over an axial window ``[lo, hi]`` around its
  prediction's projection (``+-reach``, clipped to ``[-f r_a, L + f r_b]``, ``f`` =
  :data:`TUBE_END_REACH`):

  .. math:: d_j^T (p - a) \le \rho \cos(\pi/m), \qquad lo \le t^T (p - a) \le hi

  with ``rho`` the smallest radius allowed anywhere in the window: the interpolated radius
  at the window's ends inside ``[0, L]`` and ``sqrt(r_b^2 - (hi - L)^2)`` past ``b`` (the end ball;
  likewise before ``a``), less ``shrink``. A point satisfying all ``m + 2`` rows is laterally within
  ``rho`` of the axis (the polygon is inside its circumscribed circle) at an axial position in the
  window, hence inside that segment's tube: the rows are a restriction of the tube, never a
  relaxation, also past the ends, at the last point, around corners and on tapers; and ``rho``
  is never negative, so the polygon is never empty (at worst the axis itself).

Everything is vectorized over stages and ellipsoids (the arrays are tiny, so the cost is the
number of numpy calls, not their size).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .station import Ellipsoid

_add = np.add.reduce
_min = np.minimum.reduce

#: Newton on the secular equation in :func:`keepout_halfspaces` stops when every row's step in
#: ``lambda`` is below this fraction of its smallest ``a_i^2 + lambda`` (the iterates rise
#: monotonically to the root, see there, so the step bounds the remaining error) ...
KEEPOUT_NEWTON_TOL = 1e-10
#: ... or after this many steps (a cap that slender ellipsoids, aspect 100, stay well below).
KEEPOUT_NEWTON_MAX = 40

#: half-width [m] of the axial window a stage's keep-in rows cover around its prediction's
#: projection (the knot moves much less than this within one step)
TUBE_REACH = 0.5
#: the keep-in rows may reach past a segment's ends into the end balls by this fraction of the
#: end radius (the lateral bound there is ``sqrt(1 - f^2) = 0.968`` of it), so that a stage at a
#: point (holding at the last one, turning at a corner) is not pressed against an end plane
TUBE_END_REACH = 0.25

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
        object.__setattr__(self, "_a_min", a.min(axis=1) if E else np.zeros(0))
        object.__setattr__(self, "_level_bound", {})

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

    def distance_lower_bound(self, p: np.ndarray) -> np.ndarray:
        """A lower bound on the distance [m] of points ``(M, 3)`` from every ellipsoid: ``(M, K)``.

        ``a_min (sqrt(L) - 1)`` with ``L`` the :meth:`level` and ``a_min`` the smallest semi-axis
        (the ellipsoid is the unit ball stretched by at least ``a_min`` in every direction, so a
        gap of ``sqrt(L) - 1`` in the ball's coordinates is at least ``a_min`` times as long
        outside); negative inside. Exact for spheres.
        """
        return self._a_min[None, :] * (np.sqrt(self.level(p)) - 1.0)

    def level(self, p: np.ndarray) -> np.ndarray:
        """``(p - c)^T P (p - c)`` for points ``(M, 3)`` against every ellipsoid: ``(M, K)``."""
        p = np.asarray(p, dtype=float)
        z = np.matmul(p[None, :, :] - self.centers[:, None, :], self._scaled_rot)    # (K, M, 3)
        z *= z
        return _add(z, axis=2).T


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
    normal there, so it is safe whatever the point. The point is the nearest one to within
    Newton's tolerance: ``phi(lam) = S(lam)^(-1/2)`` is concave and increasing (a power mean of
    exponent -2 of the affine ``(a_i^2 + lam) / b_i``), so from ``lam = 0`` the iterates rise
    monotonically to the root, never overshoot (``a^2 + lam`` stays positive) and converge
    quadratically; they stop when every row's step is below :data:`KEEPOUT_NEWTON_TOL` of its
    smallest ``a_i^2 + lam`` (at most :data:`KEEPOUT_NEWTON_MAX` steps; the test is one bound for
    the whole grid, from the fifth step on). The row's distance from ``p`` is then within 1e-6 m of the exact distance (tested for
    points at least 1e-3 m outside ellipsoids of aspect ratio up to 100). Inside points get the
    radial projection.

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
    for i in range(KEEPOUT_NEWTON_MAX - 1):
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
        # tested from the fifth step on (fewer never meet the tolerance far from a sphere); one
        # bound for the whole grid: the largest step against the smallest a_i^2 + lam
        if i >= 3 and step.max() <= KEEPOUT_NEWTON_TOL * den.min():
            break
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


def segment_distance_lower_bound(p0: np.ndarray, p1: np.ndarray, ell: EllipsoidSet) -> np.ndarray:
    """A lower bound [m] on the distance of each segment ``p0[i] -> p1[i]`` ``(L, 3)`` from the
    nearest ellipsoid of ``ell``: ``(L,)`` (``inf`` without ellipsoids).

    In an ellipsoid's own scaled coordinates (the unit ball) the segment's distance from the
    origin is ``s``; every point of the segment is then at least ``a_min (s - 1)`` from the
    ellipsoid (:meth:`EllipsoidSet.distance_lower_bound`).
    """
    p0 = np.asarray(p0, dtype=float).reshape(-1, 3)
    p1 = np.asarray(p1, dtype=float).reshape(-1, 3)
    if not len(ell) or not len(p0):
        return np.full(len(p0), np.inf)
    S = ell._scaled_rot                                                         # (E, 3, 3)
    y0 = np.einsum("lei,eij->lej", p0[:, None, :] - ell.centers[None], S)       # (L, E, 3)
    y1 = np.einsum("lei,eij->lej", p1[:, None, :] - ell.centers[None], S)
    dy = y1 - y0
    dd = np.sum(dy * dy, axis=2)
    t = np.clip(-np.sum(y0 * dy, axis=2) / np.where(dd > 0.0, dd, 1.0), 0.0, 1.0)
    r = np.linalg.norm(y0 + t[..., None] * dy, axis=2)
    return (ell._a_min[None, :] * (r - 1.0)).min(axis=1)


def push_out_of_keepouts(p: np.ndarray, ell: EllipsoidSet, clearance: float, passes: int = 3) -> np.ndarray:
    """Points ``(M, 3)`` moved out to at least ``clearance`` [m] from every ellipsoid of ``ell``.

    A point nearer than ``clearance`` to an ellipsoid (or inside it) moves along the outward
    normal at its nearest boundary point until it is ``clearance`` from that point; a point near
    several takes the largest such move, and the whole is repeated ``passes`` times (a move away
    from one ellipsoid can bring a point nearer to a neighbour, and the radial projection of a
    point inside is not its nearest boundary point); a pass moves only the points the previous
    one moved, so a point's result does not depend on the others given with it. Points already ``clearance``
    clear of every ellipsoid are returned unchanged (the same values, bit for bit), judged first
    by :meth:`EllipsoidSet.distance_lower_bound`, so a point far from everything costs one level
    evaluation. Where the clearance shells of two ellipsoids overlap, a point between them can
    still be nearer than ``clearance`` to one of them after the passes.

    Used to bend the plans' reference round the keep-outs (``MPCSettings.reference_clearance``:
    linger's :func:`qpmpc.reference.bend_round_keepouts`, flyby's ``BlendedPath``): tracking a
    reference that cuts into a keep-out makes the keep-out rows bind at a price of hundreds
    (OSQP then needs up to its whole budget). Not a safety check: the keep-out rows still hold
    the plan out, whatever the reference.
    """
    p = np.array(p, dtype=float, copy=True).reshape(-1, 3)
    E = len(ell)
    if E == 0 or len(p) == 0:
        return p
    todo = np.arange(len(p))                                        # points a pass may still move
    for _ in range(int(passes)):
        q = p[todo]
        near = ell.distance_lower_bound(q) < clearance              # (len(todo), E)
        if not near.any():
            break
        m, e = np.nonzero(near)
        p_star, normal, inside = nearest_boundary_points(q[m], ell.centers[e], ell.rotations[e], ell.semi_axes[e])
        n = normal / np.linalg.norm(normal, axis=1, keepdims=True)
        d = np.linalg.norm(q[m] - p_star, axis=1)
        d = np.where(inside, -d, d)                                 # signed distance from the boundary
        need = clearance - d                                        # > 0: move this far along n
        best = np.full(len(q), 1e-12 * max(clearance, 1.0))         # moves below this are rounding
        target = q.copy()
        for j in np.argsort(need):                                  # the largest need of a point wins
            if need[j] > best[m[j]]:
                best[m[j]] = need[j]
                target[m[j]] = p_star[j] + clearance * n[j]
        moved = np.any(target != q, axis=1)
        if not moved.any():
            break
        p[todo[moved]] = target[moved]
        todo = todo[moved]                                          # each point's passes are its own
    return p


def select_keepouts(p: np.ndarray, ell: EllipsoidSet, k_max: int, reach: float) -> tuple[np.ndarray, bool]:
    """For each stage position, the ellipsoids within ``reach`` of it, at most ``k_max``.

    The cheap bound ``(sqrt(level) - 1) a_min`` (a point at level ``L >= 1`` is at least that far
    from the boundary: scale the ellipsoid about its centre) keeps every ellipsoid whose true
    distance is within ``reach`` (and a few beyond, harmless: their rows are valid). Only a stage
    with more than ``k_max`` candidates has its candidates' exact distances computed (nearest
    boundary points); those beyond ``reach`` are dropped and the ``k_max`` nearest kept, so no
    ellipsoid within ``reach`` is missed unless more than ``k_max`` are.

    When the union of the stages' sets has at most ``k_max`` ellipsoids, every stage gets the
    union (a single set that provably covers every stage's reach); otherwise each stage gets its
    own set.

    Returns:
        ``(idx, saturated)``: ``(N, k_max)`` ellipsoid indices per stage in increasing order (so a
        row keeps its ellipsoid from one stage to the next where it can, as the warm start's dual
        shift expects), ``-1`` for unused rows; ``saturated`` is True when some stage had more
        than ``k_max`` ellipsoids truly within ``reach`` (the farthest were left out).
    """
    p = np.asarray(p, dtype=float)
    N = len(p)
    idx = -np.ones((N, k_max), dtype=int)
    if len(ell) == 0 or k_max == 0:
        return idx, False
    # lower bound <= reach  <=>  level <= (1 + reach / a_min)^2 (cached per reach)
    thr = ell._level_bound.get(reach)
    if thr is None:
        thr = ell._level_bound[reach] = (1.0 + reach / ell._a_min) ** 2
    cand = ell.level(p) <= thr                                       # (N, E)
    union = np.flatnonzero(cand.any(axis=0))
    if union.size <= k_max:        # no stage can have more (the common case): see below
        idx[:, : union.size] = union[None]
        return idx, False
    saturated = False
    over = np.nonzero(cand.sum(axis=1) > k_max)[0]
    if over.size:
        ks, es = np.nonzero(cand[over])
        ks = over[ks]
        ps, _, inside = nearest_boundary_points(p[ks], ell.centers[es], ell.rotations[es], ell.semi_axes[es])
        dist = np.full(cand.shape, np.inf)
        dist[ks, es] = np.where(inside, 0.0, np.linalg.norm(ps - p[ks], axis=1))
        within = dist[over] <= reach
        saturated = bool((within.sum(axis=1) > k_max).any())
        # the k_max nearest of those within reach
        rank = np.argsort(np.where(within, dist[over], np.inf), axis=1, kind="stable")[:, :k_max]
        keep = np.zeros_like(within)
        np.put_along_axis(keep, rank, np.take_along_axis(within, rank, axis=1), axis=1)
        cand[over] = keep
    union = np.flatnonzero(cand.any(axis=0))
    if union.size <= k_max:
        # the union of the stages' sets fits: it is every stage's set (it covers every stage's
        # reach, and a row at a stage beyond reach is still a valid tangent plane at that stage's
        # own nearest point), each ellipsoid in the same row at every stage. Rows that switch on
        # and off from stage to stage cost OSQP iterations (the reference flyby: p50 10 -> 5, max
        # 310 -> 115) because the warm start shifts the duals by one stage.
        idx[:, : union.size] = union[None]
        return idx, saturated
    order = np.argsort(~cand, axis=1, kind="stable")[:, :k_max]      # candidates first, by index
    used = np.take_along_axis(cand, order, axis=1)
    idx[:, : order.shape[1]] = np.where(used, order, -1)
    return idx, saturated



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
        object.__setattr__(self, "radii", np.asarray(self.radii, dtype=float))
        lengths = np.linalg.norm(seg, axis=1)
        object.__setattr__(self, "_lengths", lengths)
        object.__setattr__(self, "_starts", pts[:-1])
        object.__setattr__(self, "_seg", seg)
        object.__setattr__(self, "_seg_sq", np.einsum("ni,ni->n", seg, seg))
        with np.errstate(divide="ignore", invalid="ignore"):
            axes = seg / lengths[:, None]
        object.__setattr__(self, "_axes", axes)                     # unit axes
        object.__setattr__(self, "_axis_off", np.einsum("ni,ni->n", axes, pts[:-1]))   # t . a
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

    def _tube_rows_base(self, m: int):
        """Per segment (cached): the row normals ``(S, m + 2, 3)`` (polygon, ``t``, ``-t``), their
        offsets at the segment's start ``(S, m + 2)`` (``d_j . a``, ``t . a``, ``-t . a``),
        ``(t . a, L, r_a, r_b, -f r_a, L + f r_b, slope, r_a^2, r_b^2)`` as rows ``(9, S)``
        (``f`` = :data:`TUBE_END_REACH`) and the unit axes ``(S, 3)``."""
        key = ("rows", int(m))
        t = self._tube_cache.get(key)
        if t is None:
            dirs, off = self.tube(m)
            S = self.n_segments
            D = np.empty((S, m + 2, 3))
            D[:, :m] = dirs
            D[:, m] = self._axes
            D[:, m + 1] = -self._axes
            o = np.empty((S, m + 2))
            o[:, :m] = off
            o[:, m] = self._axis_off
            o[:, m + 1] = -self._axis_off
            L, ra, rb = self._lengths, self.radii[:-1], self.radii[1:]
            f = TUBE_END_REACH
            geo = np.ascontiguousarray(np.stack([self._axis_off, L, ra, rb, -f * ra, L + f * rb, (rb - ra) / L,
                                                 ra * ra, rb * rb]))
            t = (D, o, geo, self._axes)
            self._tube_cache[key] = t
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


def tube_rows(p: np.ndarray, seg: np.ndarray, path: Polyline, m: int, shrink: float = 0.0,
              reach: float = TUBE_REACH):
    """Keep-in rows ``D p <= e`` of segment ``seg[k]`` for each stage position ``p[k]`` (module doc).

    Each stage gets ``m`` polygon rows and two axial rows bounding ``t^T (p - a)`` to the window
    ``[lo, hi]``: ``p``'s axial coordinate ``+-reach``, clipped to ``[-f r_a, L + f r_b]`` with
    ``f`` = :data:`TUBE_END_REACH`. The polygon's circumradius is the smallest radius allowed in
    the window (the interpolated radius inside the segment, the end ball's section past an end)
    less ``shrink`` (a guard for motion between knots), never below 0.

    Returns:
        ``(D, e)``: ``(N, m + 2, 3)`` unit row normals (the ``m`` polygon directions, then ``t`` and
        ``-t``) and ``(N, m + 2)`` offsets [m].
    """
    seg = np.asarray(seg)
    Dseg, oseg, geo, axes = path._tube_rows_base(m)
    g = geo.take(seg, axis=1)                                       # (9, N), see _tube_rows_base
    # (written with few allocations: on arrays this small the cost is the number of new arrays)
    s = p * axes.take(seg, axis=0)
    s = _add(s, axis=1)
    s -= g[0]                                                        # axial coordinate t . (p - a) [m]
    # the window [lo, hi] = s -+ reach, clipped to [-f r_a, L + f r_b]
    w = np.empty((2, len(s)))
    np.subtract(s, reach, out=w[0])
    np.add(s, reach, out=w[1])
    np.maximum(w, g[4], out=w)
    np.minimum(w, g[5], out=w)
    lo, hi = w[0], w[1]
    # the smallest radius allowed over it: the linear radius at the window's end where it is
    # smaller (clamped to [0, L]), and the end balls' sections at the window's ends before a / past b
    rad = np.where(g[6] > 0, lo, hi)
    np.maximum(rad, 0.0, out=rad)
    np.minimum(rad, g[1], out=rad)
    rad *= g[6]
    rad += g[2]
    ext = np.empty((2, len(s)))
    np.negative(lo, out=ext[0])                                      # -lo
    np.subtract(hi, g[1], out=ext[1])                                # hi - L
    np.maximum(ext, 0.0, out=ext)
    ext *= ext
    np.subtract(g[7:9], ext, out=ext)                                # r_a^2 - .., r_b^2 - ..
    np.maximum(ext, 0.0, out=ext)
    sec = np.minimum(ext[0], ext[1], out=ext[0])
    np.sqrt(sec, out=sec)
    np.minimum(rad, sec, out=rad)
    rad -= shrink
    np.maximum(rad, 0.0, out=rad)
    rad *= math.cos(math.pi / m)
    e = oseg.take(seg, axis=0)
    e[:, :m] += rad[:, None]
    e[:, m] += hi
    e[:, m + 1] -= lo
    return Dseg.take(seg, axis=0), e
