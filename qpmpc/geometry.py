r"""Convex, conservative linear constraints from the planner's geometry.

* Keep-out: an ellipsoid ``E = {p : (p - c)^T P (p - c) <= 1}`` becomes, for a predicted
  position ``pbar``, the tangent half-space at the boundary point ``p*`` nearest ``pbar``:

  .. math:: n^T (p - p^*) \ge \mathrm{margin}\,|n|, \qquad n = P (p^* - c).

  ``E`` is convex and lies in ``{n^T (p - p*) <= 0}``, so any ``p`` satisfying the row is outside
  ``E`` by at least ``margin`` along ``n``. If ``pbar`` is inside ``E`` (a bad prediction) the
  boundary point on the ray from ``c`` through ``pbar`` is used instead (still a tangent plane).

* Keep-in: around a segment ``a -> b`` with unit axis ``t`` and normals ``e1, e2``, the regular
  m-gon inscribed in the circle of radius ``r``:

  .. math:: d_j^T (p - a) \le r \cos(\pi/m), \quad d_j = \cos(2\pi j/m) e_1 + \sin(2\pi j/m) e_2

  Every point satisfying all ``m`` rows is within ``r`` of the segment's line (the polygon is
  inside the circle), so the rows are a restriction of the tube, never a relaxation.

Everything is vectorized over stages and ellipsoids.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .station import Ellipsoid


@dataclass(frozen=True)
class EllipsoidSet:
    """A stack of ellipsoids in principal form, for vectorized queries.

    Attributes:
        centers: ``(K, 3)`` [m]; rotations: ``(K, 3, 3)`` local -> S; semi_axes: ``(K, 3)`` [m].
    """

    centers: np.ndarray
    rotations: np.ndarray
    semi_axes: np.ndarray

    @classmethod
    def from_ellipsoids(cls, ellipsoids: list[Ellipsoid] | tuple[Ellipsoid, ...]) -> "EllipsoidSet":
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
        y = np.einsum("mki,kij->mkj", p[:, None, :] - self.centers[None], self.rotations)
        return np.sum((y / self.semi_axes[None]) ** 2, axis=-1)

    def subset(self, idx: np.ndarray) -> "EllipsoidSet":
        return EllipsoidSet(self.centers[idx], self.rotations[idx], self.semi_axes[idx])


def nearest_boundary_points(p: np.ndarray, centers: np.ndarray, rotations: np.ndarray, semi_axes: np.ndarray,
                            iters: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest boundary point of each ellipsoid to each query point (paired, vectorized).

    Args:
        p: ``(M, 3)`` query points in S [m]; centers, rotations, semi_axes: ``(M, ...)`` the
            ellipsoid paired with each point.

    Returns:
        ``(p_star, normal, inside)``: boundary points ``(M, 3)``, outward normals
        ``P (p* - c)`` ``(M, 3)`` (not normalized), and a bool mask of queries that were inside.

    For ``y = R^T (p - c)`` outside, ``y*_i = y_i a_i^2 / (a_i^2 + lam)`` with ``lam >= 0`` the root
    of ``g(lam) = sum_i (a_i y_i / (a_i^2 + lam))^2 - 1``, which is convex and decreasing, so
    Newton's method from ``lam = 0`` converges monotonically.
    """
    y = np.einsum("mi,mij->mj", p - centers, rotations)
    a2 = semi_axes**2
    lvl = np.sum(y * y / a2, axis=1)
    inside = lvl <= 1.0
    lam = np.zeros(len(p))
    out = ~inside
    if np.any(out):
        yo, ao = y[out], a2[out]
        lo = np.zeros(len(yo))
        for _ in range(iters):
            den = ao + lo[:, None]
            t = ao * yo * yo / den**2
            g = t.sum(axis=1) - 1.0
            dg = -2.0 * (t / den).sum(axis=1)
            step = g / dg
            lo = lo - step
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
    """
    N, K = idx.shape
    active = idx >= 0
    G = np.zeros((N, K, 3))
    h = np.zeros((N, K))
    inside = np.zeros((N, K), dtype=bool)
    if np.any(active):
        kk, jj = np.nonzero(active)
        e = idx[kk, jj]
        ps, n, ins = nearest_boundary_points(p[kk], ell.centers[e], ell.rotations[e], ell.semi_axes[e])
        nn = n / np.linalg.norm(n, axis=1, keepdims=True)
        G[kk, jj] = nn
        h[kk, jj] = np.einsum("mi,mi->m", nn, ps) + margin
        inside[kk, jj] = ins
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
    """The inspection path: points ``(P, 3)`` and keep-in radii ``(P,)`` at them."""

    points: np.ndarray
    radii: np.ndarray

    def __post_init__(self):
        seg = np.diff(self.points, axis=0)
        object.__setattr__(self, "_lengths", np.linalg.norm(seg, axis=1))
        object.__setattr__(self, "_dirs_cache", {})

    def directions(self, seg: int, m: int) -> np.ndarray:
        """The tube's ``m`` normal directions around segment ``seg`` (cached)."""
        key = (int(seg), int(m))
        d = self._dirs_cache.get(key)
        if d is None:
            d = tube_directions(self.points[seg + 1] - self.points[seg], m)
            self._dirs_cache[key] = d
        return d

    @property
    def n_segments(self) -> int:
        return len(self.points) - 1

    @property
    def lengths(self) -> np.ndarray:
        return self._lengths

    @property
    def cumulative(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(self._lengths)])

    def project(self, p: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fraction along segment ``seg`` (clipped to [0, 1]) and distance of ``p`` to it."""
        a = self.points[seg]
        d = self.points[seg + 1] - a
        tau = np.clip(np.einsum("ni,ni->n", p - a, d) / np.einsum("ni,ni->n", d, d), 0.0, 1.0)
        closest = a + tau[:, None] * d
        return tau, np.linalg.norm(p - closest, axis=1)

    def distance(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For points ``(M, 3)``: distance to the polyline, nearest segment, fraction on it."""
        M = len(p)
        best = np.full(M, np.inf)
        bseg = np.zeros(M, dtype=int)
        btau = np.zeros(M)
        for s in range(self.n_segments):
            tau, dist = self.project(p, np.full(M, s))
            better = dist < best
            best = np.where(better, dist, best)
            bseg = np.where(better, s, bseg)
            btau = np.where(better, tau, btau)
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
    N = len(p)
    tau, _ = path.project(p, seg)
    r = path.radius_at(seg, tau) - shrink
    slope = np.abs(path.radii[seg + 1] - path.radii[seg]) / path.lengths[seg]
    r = r - slope * 0.5  # the radius may shrink by up to this within 0.5 m of the projection
    D = np.empty((N, m, 3))
    e = np.empty((N, m))
    cos_pm = np.cos(np.pi / m)
    for s in np.unique(seg):
        rows = seg == s
        a = path.points[s]
        dirs = path.directions(s, m)
        D[rows] = dirs
        e[rows] = (dirs @ a)[None, :] + (r[rows] * cos_pm)[:, None]
    return D, e
