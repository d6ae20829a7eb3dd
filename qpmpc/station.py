"""Station geometry: the true shapes of its bodies and the planner's keep-out ellipsoids.

Plain data shared by all three packages: ``safety`` turns the shapes into FCL objects, ``sim``
into MuJoCo geoms, and the MPC reads only the ellipsoids.

Shapes live in a body-local frame: centred at the origin, cylinder and capsule axes along local
``z``; ``Body.q`` (scalar last) rotates local vectors into S and ``Body.center`` places them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from . import ranges
from ._checks import finite_vector, unit_quaternion
from .errors import InvalidModelError
from .ranges import ranged, ranged_vector
from .rotation import quat_to_rot


@dataclass(frozen=True)
class Sphere:
    radius: float

    def __post_init__(self):
        object.__setattr__(self, "radius", ranged("radius", self.radius, ranges.SIZE))


@dataclass(frozen=True)
class _RadiusLength:
    radius: float
    length: float

    def __post_init__(self):
        object.__setattr__(self, "radius", ranged("radius", self.radius, ranges.SIZE))
        object.__setattr__(self, "length", ranged("length", self.length, ranges.SIZE))


@dataclass(frozen=True)
class Cylinder(_RadiusLength):
    """Solid cylinder along local z: ``radius`` [m], ``length`` [m] end to end."""


@dataclass(frozen=True)
class Capsule(_RadiusLength):
    """Cylinder of ``length`` (the straight part) along local z with hemispherical caps."""


@dataclass(frozen=True)
class Box:
    """Box with full edge lengths ``size = [lx, ly, lz]`` along local x, y, z [m]."""

    size: np.ndarray

    def __post_init__(self):
        s = finite_vector("size", self.size, 3)
        if np.any(s <= 0):
            raise InvalidModelError("size", f"every edge length must be > 0, got {s.tolist()}")
        object.__setattr__(self, "size", ranged_vector("size", s, ranges.SIZE))


Shape = Union[Sphere, Cylinder, Capsule, Box]


@dataclass(frozen=True)
class Ellipsoid:
    """Keep-out zone ``{p : (p - c)^T P (p - c) <= 1}`` with ``P = R diag(1/a^2) R^T``.

    Attributes:
        center: ``c`` in S [m].
        semi_axes: ``a``, along the local axes [m].
        q: local -> S rotation, scalar last.
    """

    center: np.ndarray
    semi_axes: np.ndarray
    q: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "center", ranged_vector("center", finite_vector("center", self.center, 3),
                                                         ranges.COORDINATE))
        a = finite_vector("semi_axes", self.semi_axes, 3)
        if np.any(a <= 0):
            raise InvalidModelError("semi_axes", f"every semi-axis must be > 0, got {a.tolist()}")
        object.__setattr__(self, "semi_axes", ranged_vector("semi_axes", a, ranges.SEMI_AXIS))
        object.__setattr__(self, "q", unit_quaternion("q", self.q))

    @property
    def rotation(self) -> np.ndarray:
        """Local -> S rotation matrix; its columns are the principal axes in S."""
        return quat_to_rot(self.q)

    @property
    def P(self) -> np.ndarray:
        R = self.rotation
        return R @ np.diag(1.0 / self.semi_axes**2) @ R.T

    def level(self, p: np.ndarray) -> np.ndarray:
        """``(p - c)^T P (p - c)`` for points ``p`` of shape ``(..., 3)``; < 1 inside."""
        local = (np.asarray(p, dtype=float) - self.center) @ self.rotation
        return np.sum((local / self.semi_axes) ** 2, axis=-1)


@dataclass(frozen=True)
class Body:
    """One station body: its true shape, pose, and the planner's keep-out ellipsoid."""

    name: str
    shape: Shape
    center: np.ndarray
    q: np.ndarray
    keep_out: Ellipsoid

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise InvalidModelError("name", f"expected a non-empty string, got {self.name!r}")
        if not isinstance(self.shape, (Sphere, Cylinder, Capsule, Box)):
            raise InvalidModelError("shape", f"expected a Sphere, Cylinder, Capsule or Box, got {type(self.shape).__name__}")
        if not isinstance(self.keep_out, Ellipsoid):
            raise InvalidModelError("keep_out", f"expected an Ellipsoid, got {type(self.keep_out).__name__}")
        object.__setattr__(self, "center", ranged_vector("center", finite_vector("center", self.center, 3),
                                                         ranges.COORDINATE))
        object.__setattr__(self, "q", unit_quaternion("q", self.q))

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_rot(self.q)

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """Signed distance [m] from points ``p`` (``(..., 3)`` in S) to the true shape (< 0 inside)."""
        local = (np.asarray(p, dtype=float) - self.center) @ self.rotation
        return shape_signed_distance(self.shape, local)


@dataclass(frozen=True)
class Station:
    name: str
    bodies: tuple[Body, ...]

    def __post_init__(self):
        object.__setattr__(self, "bodies", tuple(self.bodies))
        if not self.bodies:
            raise InvalidModelError("bodies", "a station needs at least one body")
        for i, b in enumerate(self.bodies):
            if not isinstance(b, Body):
                raise InvalidModelError(f"bodies[{i}]", f"expected a Body, got {type(b).__name__}")
        names = [b.name for b in self.bodies]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InvalidModelError("bodies", f"duplicate body names {dup}")

    @property
    def keep_outs(self) -> tuple[Ellipsoid, ...]:
        # a body may carry several ellipsoids (a mesh body: ``keep_outs``), each one a keep-out
        return tuple(e for b in self.bodies for e in (getattr(b, "keep_outs", ()) or (b.keep_out,)))

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """Smallest signed distance [m] from points ``p`` to any body (< 0 inside one)."""
        return np.min(np.stack([b.signed_distance(p) for b in self.bodies]), axis=0)


def shape_signed_distance(shape: Shape, p: np.ndarray) -> np.ndarray:
    """Exact signed distance [m] from local points ``p`` (``(..., 3)``) to a shape at the origin."""
    p = np.asarray(p, dtype=float)
    if isinstance(shape, Sphere):
        return np.linalg.norm(p, axis=-1) - shape.radius
    if isinstance(shape, Capsule):
        h = 0.5 * shape.length
        zc = np.clip(p[..., 2], -h, h)
        q = p.copy()
        q[..., 2] = p[..., 2] - zc
        return np.linalg.norm(q, axis=-1) - shape.radius
    if isinstance(shape, Cylinder):
        d = np.stack([np.linalg.norm(p[..., :2], axis=-1) - shape.radius, np.abs(p[..., 2]) - 0.5 * shape.length], -1)
        return _box_like(d)
    if isinstance(shape, Box):
        return _box_like(np.abs(p) - 0.5 * shape.size)
    raise TypeError(f"unknown shape {type(shape).__name__}")


def _box_like(d: np.ndarray) -> np.ndarray:
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    inside = np.minimum(np.max(d, axis=-1), 0.0)
    return outside + inside


# --------------------------------------------------------------------------------------------
# Keep-out derivation
# --------------------------------------------------------------------------------------------

def enclosing_ellipsoid(shape: Shape, center, q, grow: float) -> Ellipsoid:
    r"""The smallest-volume ellipsoid, aligned with the shape's axes, enclosing ``shape (+) B(grow)``.

    ``shape (+) B(grow)`` is the shape grown by a ball of radius ``grow`` (the vehicle radius), so
    the vehicle *centre* may be constrained outside the result. By symmetry the minimum-volume
    enclosing ellipsoid of these centrally symmetric shapes is aligned with their axes. Inclusion
    of convex sets is compared through support functions:

    .. math:: E \supseteq S \oplus B(\rho) \iff
              \sqrt{n^T \mathrm{diag}(a^2) n} \ge h_S(n) + \rho \quad \forall |n| = 1

    The volume ``prod(a)`` is minimized over the axis ratios; for each ratio the scale is the
    largest ratio of the two sides over a dense set of directions. The result is then checked on a
    four times denser set and scaled up by any shortfall plus 1e-6, so it always encloses.
    (With ``grow = 0`` this recovers the classical ``sqrt(3) L/2`` axial, ``sqrt(3/2) r`` radial
    cylinder ellipsoid and ``sqrt(3)`` times the half-sizes of a box.)
    """
    g = float(grow)
    if isinstance(shape, Sphere):
        a = np.full(3, shape.radius + g)
        return Ellipsoid(center, a * (1 + 1e-9), q)
    if isinstance(shape, (Cylinder, Capsule)):
        h = 0.5 * shape.length
        rc, off = (shape.radius, g) if isinstance(shape, Cylinder) else (0.0, shape.radius + g)
        phi = np.linspace(0.0, 0.5 * np.pi, 2001)
        s, c = np.sin(phi), np.cos(phi)
        support = h * s + rc * c + off

        def scale(t, s=s, c=c, support=support):  # t = axial / radial semi-axis
            return np.max(support / np.sqrt(t * t * s * s + c * c))

        res = minimize_scalar(lambda lt: np.log(np.exp(lt)) + 3.0 * np.log(scale(np.exp(lt))),
                              bounds=(-8.0, 8.0), method="bounded", options={"xatol": 1e-10})
        t = float(np.exp(res.x))
        phi_f = np.linspace(0.0, 0.5 * np.pi, 8001)
        b = scale(t, np.sin(phi_f), np.cos(phi_f), h * np.sin(phi_f) + rc * np.cos(phi_f) + off) * (1 + 1e-6)
        a = np.array([b, b, t * b])
        # exact final check (sampled directions miss the worst one for slender shapes): the ball of
        # radius `off` about a rim point (cylinder) or an axis end point (capsule) must fit
        return Ellipsoid(center, a * _ball_fit_scale(a, (rc, 0.0, h), off), q)
    if isinstance(shape, Box):
        half = 0.5 * shape.size

        def dirs(k):
            th = np.linspace(0.0, 0.5 * np.pi, k)
            T, P_ = np.meshgrid(th, th, indexing="ij")
            return np.stack([np.sin(T) * np.cos(P_), np.sin(T) * np.sin(P_), np.cos(T)], -1).reshape(-1, 3)

        n = dirs(121)
        sup = n @ half + g

        def scale(a, n=n, sup=sup):
            return np.max(sup / np.sqrt((n * n) @ (a * a)))

        def vol(x):
            a = np.exp(np.array([0.0, x[0], x[1]]))
            return np.sum(np.log(a)) + 3.0 * np.log(scale(a))

        x0 = np.log((half[1:] + g) / (half[0] + g))
        res = minimize(vol, x0, method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 4000})
        a = np.exp(np.array([0.0, res.x[0], res.x[1]]))
        nf = dirs(481)
        a = a * scale(a, nf, nf @ half + g) * (1 + 1e-6)
        return Ellipsoid(center, a * _ball_fit_scale(a, half, g), q)  # exact check at a corner
    raise TypeError(f"unknown shape {type(shape).__name__}")


def _inner_distance(a, p) -> float:
    """Lower bound (tight to rounding) on the distance from ``p`` inside the axis-aligned ellipsoid with
    semi-axes ``a`` to its surface. Eberly's method: the closest point is ``x_i = a_i^2 p_i / (a_i^2 + t)``
    at the root of ``sum (a_i p_i / (a_i^2 + t))^2 = 1`` on ``(-min a_i^2, 0]``; ``|x(t) - p|`` falls as
    ``t`` grows, so the bracket end above the root gives a lower bound."""
    a2 = [ai * ai for ai in a]
    lo, hi = -min(a2), 0.0
    for _ in range(200):
        t = 0.5 * (lo + hi)
        if t <= lo or t >= hi:
            break
        if sum((ai * pi / (a2i + t)) ** 2 for ai, pi, a2i in zip(a, p, a2)) > 1.0:
            lo = t
        else:
            hi = t
    return float(np.sqrt(sum((pi * hi / (a2i + hi)) ** 2 for pi, a2i in zip(p, a2))))


def _ball_fit_scale(a, p, rho: float) -> float:
    """Smallest ``s >= 1`` (to ~1e-12) such that the ball of radius ``rho`` about ``p`` lies in the
    ellipsoid with semi-axes ``s * a`` (both centred on the origin, axis-aligned).

    The distance from a point of a convex set to its boundary is concave, so a symmetric convex
    shape grown by ``rho`` lies in the ellipsoid exactly when the balls about its extreme points do:
    the box corners, a cylinder's rim, a capsule's segment end points (with ``rho`` plus its radius).
    """
    a = [float(x) for x in a]
    scale_ref = max(a)
    # zero coordinates nudged off the axis planes (Eberly's root is unique for p_i > 0); the margin
    # below covers the nudge
    p = [max(abs(float(x)), 1e-12 * scale_ref) for x in p]
    need = rho + 4e-12 * scale_ref

    def fits(s: float) -> bool:
        sa = [s * x for x in a]
        if sum((pi / ai) ** 2 for pi, ai in zip(p, sa)) >= 1.0:
            return False
        return rho <= 0.0 or _inner_distance(sa, p) >= need

    if fits(1.0):
        return 1.0
    lo, hi = 1.0, (float(np.linalg.norm(p)) + need) / min(a) * (1 + 1e-9) + 1e-9  # a sphere that holds the ball
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if fits(mid):
            hi = mid
        else:
            lo = mid
    return hi * (1 + 1e-12)


# --------------------------------------------------------------------------------------------
# Checking a given keep-out
# --------------------------------------------------------------------------------------------

def ellipsoid_inner_distance(y: np.ndarray, a) -> np.ndarray:
    """Signed distance from points ``y`` (``(n, 3)``, in the ellipsoid's own frame) to the surface of
    the axis-aligned ellipsoid with semi-axes ``a``: positive inside, negative outside.

    Eberly's method: the nearest surface point is ``x_i = a_i^2 y_i / (a_i^2 + t)`` at the root of
    ``F(t) = sum (a_i y_i / (a_i^2 + t))^2 - 1``, which decreases in ``t``. The root lies in
    ``(-min a_i^2, 0]`` for points inside, where it is sought in ``v = log(t + min a_i^2)`` (it can
    lie within rounding of ``-min a_i^2``, where ``t`` itself would lose every digit), and in
    ``[0, max a_i |y| + max a_i^2]`` outside. Newton's method, safeguarded by bisection of the
    bracket (vectorized; it stops when every step is below 1e-13 relative, at most 100 steps).
    Coordinates on the axis planes are nudged by ``1e-12 max a`` (where the root is not unique),
    which moves the result by at most that much.
    """
    a = np.asarray(a, dtype=float)
    a2 = a * a
    y = np.abs(np.atleast_2d(np.asarray(y, dtype=float)))
    y = np.maximum(y, 1e-12 * a.max())
    inside = np.sum((y / a) ** 2, axis=1) <= 1.0
    i_min = int(np.argmin(a2))
    shift = np.where(inside[:, None], a2 - a2[i_min], a2)        # a_i^2 + t = shift_i + u(v)
    ay2 = (a * y) ** 2
    lo = np.where(inside, np.log(np.maximum(a[i_min] * y[:, i_min], 1e-300)), 0.0)
    hi = np.where(inside, np.log(a2[i_min]), a.max() * np.linalg.norm(y, axis=1) + a2.max())
    v = np.where(inside, hi, lo)                         # t = 0: on the near side of the root
    for _ in range(100):
        u = np.where(inside, np.exp(v), v)
        den = shift + u[:, None]
        f = np.sum(ay2 / den**2, axis=1) - 1.0
        df = -2.0 * np.sum(ay2 / den**3, axis=1) * np.where(inside, u, 1.0)
        up = f > 0.0                                     # the root lies above v
        lo = np.where(up, v, lo)
        hi = np.where(up, hi, v)
        with np.errstate(divide="ignore", invalid="ignore"):
            nv = v - f / df
        bad = ~np.isfinite(nv) | (nv <= lo) | (nv >= hi)
        nv = np.where(bad, 0.5 * (lo + hi), nv)
        done = np.abs(nv - v) <= 1e-13 * np.maximum(1.0, np.abs(v))
        v = nv
        if np.all(done):
            break
    w = np.where(inside, np.exp(v), v)
    t = np.where(inside, w - a2[i_min], w)
    dist = np.abs(t) * np.linalg.norm(y / (shift + w[:, None]), axis=1)
    return np.where(inside, dist, -dist)


def keep_out_shortfall(shape: Shape, center, q, keep_out: Ellipsoid, grow: float) -> tuple[float, np.ndarray]:
    r"""How far [m] the shape grown by a ball of radius ``grow`` reaches outside ``keep_out``
    (``<= 0``: the ellipsoid encloses it), and the point of the shape (in S) where it reaches
    farthest. (For a cylinder that a quick sufficient test finds well inside, the negative value
    returned is a bound on the margin, not the margin itself.)

    Exact, through extreme points: ``-d`` (the signed distance to the ellipsoid's surface,
    positive inside) is convex, so its largest value over a convex shape is at an extreme point,
    and a ball of radius ``rho`` about a point at signed depth ``d`` reaches ``rho - d`` beyond the
    surface. The extreme points are the centre (sphere, with ``rho = grow + radius``), the two
    segment ends (capsule, likewise), the eight corners (box) and the two rim circles (cylinder:
    240 angles, then 33 angles about each of the worst four, three times, to about 6e-6 rad; the
    function is smooth there, so the error in the value is of order 1e-10 m).
    """
    g = float(grow)
    R_b = quat_to_rot(np.asarray(q, dtype=float))
    c_b = np.asarray(center, dtype=float)
    R_e = keep_out.rotation
    a = keep_out.semi_axes

    def to_e(local: np.ndarray) -> np.ndarray:
        return (c_b + local @ R_b.T - keep_out.center) @ R_e

    # a quick sufficient test first: a point at level s^2 < 1 lies at least (1 - s) min(a) inside
    # (the ellipsoid scaled by s through it lies inside); on a rim circle s = |M x(phi)| changes by
    # at most rc |M R_b[:, :2]| per radian, which bounds it between 720 sampled angles
    if isinstance(shape, Cylinder):
        rc, h = shape.radius, 0.5 * shape.length
        M = np.diag(1.0 / a) @ R_e.T
        phi = np.arange(720) * (2 * np.pi / 720)
        ring = np.stack([rc * np.cos(phi), rc * np.sin(phi), np.zeros_like(phi)], -1)
        lip = rc * np.linalg.norm(M @ R_b[:, :2], 2) * (np.pi / 720)
        s_hi = max(float(np.max(np.linalg.norm((to_e(ring + [0.0, 0.0, z])) / a, axis=1))) for z in (h, -h)) + lip
        margin = (1.0 - s_hi) * float(a.min()) - g
        if s_hi < 1.0 and margin >= 0.0:
            return -margin, c_b + R_b @ np.array([rc, 0.0, h])

    if isinstance(shape, Sphere):
        pts, rho = np.zeros((1, 3)), g + shape.radius
    elif isinstance(shape, Capsule):
        h = 0.5 * shape.length
        pts, rho = np.array([[0.0, 0.0, h], [0.0, 0.0, -h]]), g + shape.radius
    elif isinstance(shape, Box):
        half = 0.5 * shape.size
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        pts, rho = signs * half, g
    elif isinstance(shape, Cylinder):
        rc, h, rho = shape.radius, 0.5 * shape.length, g

        def rim(phi, z):
            phi = np.atleast_1d(phi)
            return np.stack([rc * np.cos(phi), rc * np.sin(phi), np.full(phi.shape, z)], -1)

        zs = (h, -h)
        phis = [np.arange(240) * (2 * np.pi / 240)] * 2
        step = 2 * np.pi / 240
        for stage in range(4):  # the worst 4 angles, then 33 angles about each, three times: ~6e-6 rad
            pts_now = np.concatenate([rim(phi, z) for phi, z in zip(phis, zs)])
            d = ellipsoid_inner_distance(to_e(pts_now), a)
            n0 = len(phis[0])
            ds = (d[:n0], d[n0:])
            if stage == 3:
                break
            phis = [(phi[np.argsort(dz)[:4]][:, None] + np.linspace(-step, step, 33)[None, :]).ravel()
                    for phi, dz in zip(phis, ds)]
            step = step / 16
        pts = np.array([rim(phi[int(np.argmin(dz))], z)[0] for phi, dz, z in zip(phis, ds, zs)])
    else:
        raise TypeError(f"unknown shape {type(shape).__name__}")
    short = rho - ellipsoid_inner_distance(to_e(pts), a)
    k = int(np.argmax(short))
    return float(short[k]), c_b + R_b @ pts[k]
