r"""Keep-out ellipsoids from a triangle mesh, conservative by construction.

The pipeline (issue 15, "keep-outs from geometry"):

1. **Approximate convex decomposition** with CoACD (:func:`decompose`; its concavity
   ``threshold`` and ``seed`` are arguments, results cached in memory by the mesh's hash).
2. **One ellipsoid per part**: Khachiyan's algorithm (:func:`mvee`, tolerance ``tol`` on the
   weight update) gives a near minimum-volume ellipsoid of the part's points *grown* by the
   vehicle radius (each hull vertex plus 14 points of its sphere). That only fixes the ellipsoid's
   centre, axes and axis ratios.
3. **Exact fit** (:func:`fit_exact`): the ellipsoid is scaled about its centre to the smallest
   factor for which the ball of radius ``r`` about *every* assigned vertex lies inside. The
   distance from a vertex to the boundary is bounded from below by Eberly's bisection, so a
   vertex passes only when its ball provably fits.
4. **Every original face covered**: the parts are CoACD's approximation, so each face of the
   input mesh is assigned to an ellipsoid that already holds its three vertex balls, or else to
   the one it fits best, whose fit is then redone with the face's vertices. A triangle grown by
   ``r`` is the hull of its three vertex balls, so every grown face lies in its (convex) ellipsoid:
   the grown *surface* is inside the union, which is what a vehicle starting outside can reach.
5. **Greedy merging**: the pair whose merged ellipsoid (fitted as above to both vertex sets) adds
   the least volume is merged while ``V(merged) <= (1 + merge_fraction) * V(E_1 u E_2)`` (the
   union's volume by 4000 seeded samples of the merged ellipsoid).

:func:`volume_report` then estimates, by seeded Monte Carlo, the volume of the union of the
ellipsoids and of the grown true shape (inside the mesh or within ``r`` of its surface).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from qpmpc.errors import InvalidModelError
from qpmpc.rotation import quat_to_rot, rot_to_quat
from qpmpc.station import Ellipsoid

from .meshbody import MeshShape

log = logging.getLogger(__name__)

#: Khachiyan stopping tolerance: relative optimality gap of the point weights (see :func:`mvee`)
MVEE_TOL = 1e-3
#: default greedy merge rule: merge while the merged ellipsoid is at most this much larger
#: (relative) than the union of the two it replaces
MERGE_FRACTION = 0.15
#: default CoACD concavity threshold and largest number of parts
COACD_THRESHOLD = 0.08
COACD_MAX_PARTS = 8

# 6 axis and 8 diagonal directions: the sphere points that seed the grown-part MVEE
_SEED_DIRS = np.vstack([np.eye(3), -np.eye(3),
                        np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) / np.sqrt(3.0)])

_decomposition_cache: dict = {}


# --------------------------------------------------------------------------------------------
# Convex decomposition
# --------------------------------------------------------------------------------------------

def decompose(shape: MeshShape, *, threshold: float = COACD_THRESHOLD, max_parts: int = COACD_MAX_PARTS,
              seed: int = 0, preprocess_resolution: int = 50) -> list[np.ndarray]:
    """CoACD's approximate convex decomposition: a list of part vertex arrays ``(k, 3)`` (local frame).

    Cached in memory on (mesh hash, threshold, max_parts, seed, preprocess_resolution).
    """
    key = (shape.digest, float(threshold), int(max_parts), int(seed), int(preprocess_resolution))
    hit = _decomposition_cache.get(key)
    if hit is not None:
        return [p.copy() for p in hit]
    import coacd

    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(shape.vertices, dtype=np.float64), np.asarray(shape.faces, dtype=np.int32))
    # a watertight mesh needs no manifold remeshing (CoACD's slow preprocessing step)
    parts = coacd.run_coacd(mesh, threshold=float(threshold), max_convex_hull=int(max_parts), seed=int(seed),
                            preprocess_mode="off" if shape.watertight else "on",
                            preprocess_resolution=int(preprocess_resolution))
    out = [np.asarray(v, dtype=float) for v, _f in parts if len(v) >= 4]
    if not out:
        raise InvalidModelError("file", "the convex decomposition of this mesh returned no parts")
    _decomposition_cache[key] = [p.copy() for p in out]
    return out


# --------------------------------------------------------------------------------------------
# Minimum-volume enclosing ellipsoid (Khachiyan) and the exact fit
# --------------------------------------------------------------------------------------------

def mvee(points: np.ndarray, tol: float = MVEE_TOL, max_iter: int = 100_000) -> tuple[np.ndarray, np.ndarray]:
    r"""Khachiyan's algorithm with Todd and Yildirim's away steps: ``(c, A)`` with
    ``(p - c)^T A (p - c) <= 1`` for every point.

    The weights ``u`` of the points (the dual of the minimum-volume problem) are iterated until
    ``max_i M_i <= (1 + tol)(d + 1)`` and ``M_k >= (1 - tol)(d + 1)`` on every point that keeps
    weight, ``M_i = q_i^T X(u)^{-1} q_i`` with ``q_i = [p_i; 1]``: the ellipsoid is then within a
    factor ``(1 + tol)^{d/2}`` of the minimum volume. ``A`` is finally divided by the largest level,
    so every point is inside *exactly*. ``X^{-1}`` and ``M`` follow each rank-one weight change by
    Sherman-Morrison (recomputed from scratch every 100 iterations against round-off).
    """
    P = np.asarray(points, dtype=float)
    n, d = P.shape
    if n <= d:
        raise InvalidModelError("points", f"an ellipsoid in 3-D needs at least 4 points, got {n}")
    Q = np.hstack([P, np.ones((n, 1))])                       # rows q_i
    u = np.full(n, 1.0 / n)
    m = d + 1.0
    Xi = M = None
    for it in range(max_iter):
        if it % 100 == 0:
            Xi = np.linalg.inv((Q.T * u) @ Q)
            M = np.einsum("ij,jk,ik->i", Q, Xi, Q)
        j = int(np.argmax(M))
        live = u > 0
        k = int(np.flatnonzero(live)[np.argmin(M[live])])
        up, down = M[j] / m - 1.0, 1.0 - M[k] / m
        if max(up, down) <= tol:
            break
        if up >= down:
            i, s = j, (M[j] - m) / (m * (M[j] - 1.0))
        else:  # away step: move weight off the point that needs it least (never below zero)
            i = k
            s = max((M[k] - m) / (m * (M[k] - 1.0)), -u[k] / (1.0 - u[k]))
        w = Q @ (Xi @ Q[i])
        g = s / (1.0 - s)
        den = 1.0 + g * M[i]
        Xi = (Xi - g * np.outer(Xi @ Q[i], Q[i] @ Xi) / den) / (1.0 - s)
        M = (M - g * w * w / den) / (1.0 - s)
        u = (1.0 - s) * u
        u[i] += s
        u[u < 1e-15] = 0.0
    c = P.T @ u
    S = (P.T * u) @ P - np.outer(c, c)
    A = np.linalg.inv(S) / d
    diff = P - c
    levels = np.einsum("ij,jk,ik->i", diff, A, diff)
    return c, A / max(float(levels.max()), 1e-300)


def _axes(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(semi-axes, rotation with det +1) of ``{x : x^T A x <= 1}``."""
    w, R = np.linalg.eigh(0.5 * (A + A.T))
    if np.linalg.det(R) < 0:
        R[:, 0] = -R[:, 0]
    return 1.0 / np.sqrt(w), R


def _inner_distance(a: np.ndarray, p: np.ndarray, iters: int = 80) -> np.ndarray:
    """Lower bounds on the distances from points ``p`` (``(n, 3)``, inside, local axes) to the
    boundary of the axis-aligned ellipsoid with semi-axes ``a``.

    Eberly: the closest boundary point is ``x_i = a_i^2 p_i / (a_i^2 + t)`` at the root of
    ``F(t) = sum (a_i p_i / (a_i^2 + t))^2 - 1`` on ``(-min a_i^2, 0]``. ``F`` falls with ``t`` and
    ``|x(t) - p|`` falls as ``t`` rises to 0, so the upper end of the bisection bracket gives a
    lower bound. Coordinates are taken by magnitude (symmetry) and nudged off zero by ``eps``; the
    caller adds ``eps`` to the margin.
    """
    a2 = a * a
    lo = np.full(len(p), -a2.min())
    hi = np.zeros(len(p))
    for _ in range(iters):
        t = 0.5 * (lo + hi)
        F = np.sum((a * p / (a2 + t[:, None])) ** 2, axis=1) - 1.0
        up = F > 0.0
        lo = np.where(up, t, lo)
        hi = np.where(up, hi, t)
    return np.sqrt(np.sum((p * hi[:, None] / (a2 + hi[:, None])) ** 2, axis=1))


def balls_inside(e: Ellipsoid, points: np.ndarray, r: float) -> np.ndarray:
    """For each point (in S), whether the ball of radius ``r`` about it provably lies in ``e``."""
    local = (np.asarray(points, float) - e.center) @ e.rotation
    eps = 1e-9 * float(e.semi_axes.max())
    p = np.maximum(np.abs(local), eps)
    inside = np.sum((p / e.semi_axes) ** 2, axis=1) < 1.0
    ok = inside.copy()
    if r > 0 and np.any(inside):
        ok[inside] = _inner_distance(e.semi_axes, p[inside]) >= r + 2 * eps
    return ok


def fit_exact(c: np.ndarray, R: np.ndarray, a: np.ndarray, points: np.ndarray, r: float) -> Ellipsoid:
    """The ellipsoid of centre ``c``, axes ``R`` and axis ratios ``a``, scaled to the smallest factor
    (bisection to 1e-9 relative, then rounded up) for which every ball ``B(p, r)`` lies inside."""
    q = rot_to_quat(R)

    def make(s):
        return Ellipsoid(c, s * a, q)

    def fits(s):
        return bool(np.all(balls_inside(make(s), points, r)))

    hi = 1.0
    while not fits(hi):
        hi *= 1.5
        if hi > 1e6:
            raise InvalidModelError("keep_out", "cannot fit an ellipsoid around this mesh part")
    lo = hi / 1.5
    while fits(lo) and lo > 1e-6:
        hi, lo = lo, lo / 1.5
    while hi - lo > 1e-9 * hi:
        mid = 0.5 * (lo + hi)
        if fits(mid):
            hi = mid
        else:
            lo = mid
    e = make(hi * (1 + 1e-9))
    # the final answer is re-checked, never assumed from the bisection
    if not fits(hi * (1 + 1e-9)):  # pragma: no cover - bisection invariant
        raise InvalidModelError("keep_out", "exact ellipsoid fit failed")
    return e


def grown_mvee(points: np.ndarray, r: float, tol: float = MVEE_TOL) -> Ellipsoid:
    """A conservative ellipsoid around ``points (+) B(r)``: Khachiyan on the hull vertices and 14
    points of each one's sphere, then :func:`fit_exact` on the hull vertices with radius ``r``."""
    P = np.asarray(points, float)
    try:
        hv = P[ConvexHull(P).vertices]
    except QhullError:  # flat or degenerate part: every point is a candidate extreme point
        hv = P
    seeds = (hv[:, None, :] + max(r, 1e-6 * np.ptp(hv, axis=0).max()) * _SEED_DIRS[None]).reshape(-1, 3)
    c, A = mvee(seeds, tol)
    a, R = _axes(A)
    return fit_exact(c, R, a, hv, r)


def _merge_cost(m: Ellipsoid, e1: Ellipsoid, e2: Ellipsoid, seed: int, n: int = 4000) -> float:
    """``V(m) / V(e1 u e2) - 1``: the volume a merge adds over the two it replaces, with the union
    measured by ``n`` seeded uniform samples of ``m`` (relative error about ``1/sqrt(n)``)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d *= (rng.random(n) ** (1.0 / 3.0) / np.linalg.norm(d, axis=1))[:, None]
    x = m.center + (d * m.semi_axes) @ m.rotation.T
    frac = float(np.mean((e1.level(x) <= 1.0) | (e2.level(x) <= 1.0)))
    return np.inf if frac == 0 else 1.0 / frac - 1.0


def volume(e: Ellipsoid) -> float:
    return float(4.0 / 3.0 * np.pi * np.prod(e.semi_axes))


# --------------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class KeepOuts:
    """Keep-out ellipsoids of one mesh body, in the body-local frame unless placed.

    Attributes:
        ellipsoids: the merged, conservative ellipsoids.
        parts: number of CoACD parts before merging.
        radius: the growth radius [m] (the vehicle radius).
    """

    ellipsoids: tuple[Ellipsoid, ...]
    parts: int
    radius: float

    def placed(self, center, q) -> tuple[Ellipsoid, ...]:
        """The ellipsoids in S for a body at ``center`` with attitude ``q`` (scalar last)."""
        from qpmpc.rotation import quat_mul

        R = quat_to_rot(np.asarray(q, float))
        return tuple(Ellipsoid(R @ e.center + np.asarray(center, float), e.semi_axes, quat_mul(np.asarray(q, float), e.q))
                     for e in self.ellipsoids)


def mesh_keep_outs(shape: MeshShape, radius: float, *, threshold: float = COACD_THRESHOLD,
                   max_parts: int = COACD_MAX_PARTS, merge_fraction: float = MERGE_FRACTION, seed: int = 0,
                   tol: float = MVEE_TOL) -> KeepOuts:
    """Conservative keep-out ellipsoids (local frame) for ``shape`` grown by ``radius`` [m].

    Guarantee (checked by the tests): for every face of the mesh, one ellipsoid holds the ball of
    radius ``radius`` about each of its three vertices, hence the whole face grown by ``radius``.
    """
    if not np.isfinite(radius) or radius < 0:
        raise InvalidModelError("radius", f"expected a finite number >= 0, got {radius!r}")
    if not 0 <= merge_fraction < 10:
        raise InvalidModelError("merge_fraction", f"expected a number in [0, 10), got {merge_fraction!r}")
    V, F = shape.vertices, shape.faces
    parts = decompose(shape, threshold=threshold, max_parts=max_parts, seed=seed)
    groups = [p for p in parts]
    ells = [grown_mvee(p, radius, tol) for p in groups]

    # every original face: its vertices join a group whose ellipsoid holds them, or else the
    # best-fitting group, which is refitted; a refit may drop faces it held incidentally, so
    # repeat (groups only grow, so this ends; at worst one group holds every vertex)
    for _ in range(50):
        fits = np.stack([balls_inside(e, V, radius) for e in ells])      # (K, n)
        face_fit = fits[:, F].all(axis=2)                                # (K, m)
        loose = np.flatnonzero(~face_fit.any(axis=0))
        if not len(loose):
            break
        worst = np.stack([e.level(V[F[loose]].reshape(-1, 3)).reshape(-1, 3).max(axis=1) for e in ells])
        best = np.argmin(worst, axis=0)
        for k in np.unique(best):
            groups[k] = np.vstack([groups[k], V[np.unique(F[loose[best == k]])]])
            ells[k] = grown_mvee(groups[k], radius, tol)
    else:  # pragma: no cover - groups grow every round
        raise InvalidModelError("keep_out", "could not cover every face of the mesh with keep-out ellipsoids")
    # make each face's vertices part of the group of one ellipsoid that holds them, so that every
    # later refit (merging) keeps holding them
    owner = np.argmax(face_fit, axis=0)
    for k in range(len(ells)):
        mine = F[owner == k]
        if len(mine):
            groups[k] = np.vstack([groups[k], V[np.unique(mine)]])
    # faces of one group stay inside its ellipsoid through merging: a merged group's points are
    # the union of both, and the merged ellipsoid is fitted to all of them
    while len(ells) > 1:
        best = None
        for i in range(len(ells)):
            for j in range(i + 1, len(ells)):
                m = grown_mvee(np.vstack([groups[i], groups[j]]), radius, tol)
                cost = _merge_cost(m, ells[i], ells[j], seed)
                if best is None or cost < best[0]:
                    best = (cost, i, j, m)
        cost, i, j, m = best
        if cost > merge_fraction:
            break
        groups[i] = np.vstack([groups[i], groups[j]])
        ells[i] = m
        del groups[j], ells[j]
    held = np.stack([balls_inside(e, V, radius) for e in ells])[:, F].all(axis=2).any(axis=0)
    if not held.all():  # pragma: no cover - guaranteed by the construction above
        raise InvalidModelError("keep_out", f"{int((~held).sum())} faces are not held by the keep-out ellipsoids")
    return KeepOuts(tuple(ells), len(parts), float(radius))


# --------------------------------------------------------------------------------------------
# Volume report
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class VolumeReport:
    """Monte Carlo volumes [m^3] and the relative volume the ellipsoids add over the grown shape."""

    count: int
    union_m3: float
    grown_m3: float
    samples: int

    @property
    def added_fraction(self) -> float:
        return self.union_m3 / self.grown_m3 - 1.0


def volume_report(shape: MeshShape, keep: KeepOuts, *, samples: int = 40_000, seed: int = 0,
                  surface_spacing: float | None = None) -> VolumeReport:
    """Seeded Monte Carlo of ``V(union of ellipsoids)`` and ``V(shape (+) B(r))`` in the box that
    holds the ellipsoids. A sample is in the grown shape when it is inside the mesh (ray parity,
    :func:`sim.autonomy.raycast.inside_mesh`) or within ``r`` of the surface; the surface distance
    is taken to a dense even sampling (spacing ``surface_spacing``, default ``r / 10``), which
    overestimates it by at most that spacing (so the grown volume is slightly underestimated)."""
    from .raycast import inside_mesh
    from .surface import sample_mesh

    rng = np.random.default_rng(seed)
    ells = keep.ellipsoids
    lo = np.min([e.center - np.abs(e.rotation) @ e.semi_axes for e in ells], axis=0)
    hi = np.max([e.center + np.abs(e.rotation) @ e.semi_axes for e in ells], axis=0)
    X = lo + (hi - lo) * rng.random((samples, 3))
    in_union = np.zeros(samples, bool)
    for e in ells:
        in_union |= e.level(X) <= 1.0
    r = keep.radius
    h = surface_spacing or max(r / 10.0, 1e-3)
    area = float(np.sum(0.5 * np.linalg.norm(np.cross(shape.triangles[:, 1] - shape.triangles[:, 0],
                                                        shape.triangles[:, 2] - shape.triangles[:, 0]), axis=1)))
    n_surf = int(min(2_000_000, max(10_000, 2.0 * area / (h * h))))
    pts, _ = sample_mesh(shape, n_surf, seed=seed + 1)
    d, _ = cKDTree(np.vstack([pts, shape.vertices])).query(X)
    in_grown = d <= r
    rest = ~in_grown
    if np.any(rest):
        in_grown[rest] = inside_mesh(shape, X[rest])
    box = float(np.prod(hi - lo))
    return VolumeReport(len(ells), box * in_union.mean(), box * in_grown.mean(), samples)


def describe_keep_outs(body, radius: float, samples: int = 10_000, seed: int = 0) -> str:
    """One ``qpmpc check`` line for a mesh body: its triangles, its keep-out ellipsoids and the
    volume they add over the mesh grown by ``radius`` (seeded Monte Carlo, :func:`volume_report`)."""
    from .meshbody import body_keep_outs, world_vertices

    shape = body.shape
    placed = MeshShape(world_vertices(shape, body.center, body.q), shape.faces, shape.file)
    kos = body_keep_outs(body)
    rep = volume_report(placed, KeepOuts(tuple(kos), len(kos), float(radius)), samples=samples, seed=seed)
    closed = "closed" if shape.watertight else "not closed"
    return (f"{body.name}: mesh of {len(shape.faces)} triangles ({closed}), {len(kos)} keep-out ellipsoid(s) adding "
            f"{100 * rep.added_fraction:.0f}% volume over the mesh grown by {radius:g} m "
            f"({rep.grown_m3:.3g} m^3; Monte Carlo, {samples} samples)")
