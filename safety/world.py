"""The station's true shapes as FCL objects, and sphere clearance queries against them.

The monitor judges collisions against the *true* geometry (``qpmpc.station`` shapes), never the
planner's keep-out ellipsoids. This module owns the only translation of those shapes into FCL.

What was checked about python-fcl 0.7 (and is pinned by ``tests/test_world.py``):

* ``fcl.Box(lx, ly, lz)`` takes full edge lengths; ``fcl.Cylinder(radius, lz)`` has its axis on
  local z and ``lz`` end to end (as :class:`qpmpc.station.Cylinder`); ``fcl.Capsule(radius, lz)``
  has ``lz`` = the straight part (as :class:`qpmpc.station.Capsule`).
* ``fcl.Transform`` built from a 4-vector reads it **scalar first** (Eigen ``Quaterniond(w, x, y,
  z)``); we always pass a rotation matrix instead, so no quaternion order crosses into FCL.
* ``fcl.distance`` only overwrites a ``DistanceResult`` whose ``min_distance`` is larger than the
  new one (results are sticky), so every query builds a fresh request and result.
* For a sphere against a box, cylinder, capsule or sphere, unsigned ``fcl.distance`` of separated
  objects is exact (FCL's analytic sphere-primitive routines; ~1e-15 m). With
  ``enable_signed_distance`` it goes through GJK/EPA and is off by ~1e-6 m even when separated,
  and penetration distances through EPA are known to be unreliable (fcl issues #244, #570). The
  penetration depth is therefore taken from ``fcl.collide`` with contacts, whose sphere-primitive
  routines report the exact depth (the smallest translation that separates the two).
* The AABB-tree broad phase prunes a node when its AABB distance is *not smaller* than the
  distance the callback returned (``d < min_dist``, strict), and the AABB distance of
  overlapping boxes is 0 (fcl issue #403). The callback therefore never returns less than a
  small positive number, so every body whose AABB touches the query's AABB is visited and the
  deepest penetration is found, not just the first one.
* Capsule-versus-box/cylinder distance (a swept sphere as a capsule) goes through GJK and was
  found up to 1.4e-3 m too *large*; the sweep therefore samples spheres instead.
* A triangle mesh is a BVH of its *faces*: FCL measures the distance to the surface, so a sphere
  wholly inside a closed mesh is reported clear of it, and its sphere-mesh penetration depths are
  per triangle. A mesh body's clearance is therefore the centre's exact distance to the faces (a
  point query) minus the radius, signed for a watertight mesh by containment (ray parity against
  the faces, our own test, majority of three fixed directions): inside, ``-(d_centre + radius)``,
  the depth that separates them, as for the primitives.
"""

from __future__ import annotations

import bisect
import math
from typing import NamedTuple

import fcl
import numpy as np

from qpmpc.errors import ShapeError
from qpmpc.station import Box, Capsule, Cylinder, Sphere, Station

#: The smallest distance the broad-phase callback reports back to FCL [m] (see module notes).
_PRUNE_FLOOR = 1e-9
#: Radius of the sphere that stands for a point in FCL's distance queries [m].
_POINT_RADIUS = 1e-9
#: The default distance request, shared: python-fcl's request is plain data that fcl.distance only
#: reads (the *result* is what must be fresh per query)
_DISTANCE_REQUEST = fcl.DistanceRequest()


class Clearance(NamedTuple):
    """One clearance query: distance from the sphere surface to the nearest body [m] (< 0 when
    overlapping: minus the penetration depth) and that body's name."""

    distance: float
    body: str


class SweptClearance(NamedTuple):
    """The smallest clearance of a sphere moved along a polyline.

    Attributes:
        distance: smallest clearance [m] (< 0: the sweep overlaps a body by that depth).
        body: the body nearest at that place.
        point: sphere centre in S where it occurs [m].
        s: arc length along the polyline at ``point`` [m].
        samples: sphere queries spent (cost figure).
    """

    distance: float
    body: str
    point: np.ndarray
    s: float
    samples: int


def fcl_geometry(shape):
    """The FCL geometry of a ``qpmpc.station`` shape, in the same local frame."""
    if isinstance(shape, Sphere):
        return fcl.Sphere(float(shape.radius))
    if isinstance(shape, Box):
        lx, ly, lz = (float(v) for v in shape.size)
        return fcl.Box(lx, ly, lz)
    if isinstance(shape, Cylinder):
        return fcl.Cylinder(float(shape.radius), float(shape.length))
    if isinstance(shape, Capsule):
        return fcl.Capsule(float(shape.radius), float(shape.length))
    if hasattr(shape, "vertices") and hasattr(shape, "faces"):  # a triangle mesh: a BVH of its faces
        m = fcl.BVHModel()
        m.beginModel(len(shape.vertices), len(shape.faces))
        m.addSubModel(np.asarray(shape.vertices, dtype=float), np.asarray(shape.faces, dtype=np.int32))
        m.endModel()
        return m
    raise TypeError(f"no FCL geometry for shape {type(shape).__name__}")


class _ClosedMesh:
    """Point containment in a watertight triangle mesh body, by ray parity (no FCL, no trimesh)."""

    #: three fixed directions drawn at random once (seed 20261215): unlike "nice" directions
    #: such as (1, 1, 1) they meet a mesh's edges and vertices only by coincidence, where a hit
    #: would count twice; the majority of the three votes covers that coincidence
    _DIRS = np.array([[0.60117213, -0.77298831, 0.20268483],
                      [-0.38693948, 0.06347722, 0.91991765],
                      [-0.38080321, 0.53884256, -0.75142372]])

    def __init__(self, body):
        tri = np.asarray(body.shape.vertices, dtype=float)[np.asarray(body.shape.faces, dtype=np.int64)]
        self._a = tri[:, 0]
        self._e1 = tri[:, 1] - tri[:, 0]
        self._e2 = tri[:, 2] - tri[:, 0]
        self._lo, self._hi = tri.reshape(-1, 3).min(axis=0), tri.reshape(-1, 3).max(axis=0)
        self._center = np.asarray(body.center, dtype=float)
        self._rot = np.asarray(body.rotation, dtype=float)

    def contains(self, p: np.ndarray) -> bool:
        x = (np.asarray(p, dtype=float) - self._center) @ self._rot  # S -> the mesh's local frame
        if np.any(x < self._lo) or np.any(x > self._hi):
            return False
        votes = 0
        for d in self._DIRS:  # Moeller-Trumbore, all faces at once
            h = np.cross(d, self._e2)
            det = np.einsum("ij,ij->i", self._e1, h)
            ok = np.abs(det) > 1e-14
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            sv = x - self._a
            u = inv * np.einsum("ij,ij->i", sv, h)
            qv = np.cross(sv, self._e1)
            v = inv * (qv @ d)
            t = inv * np.einsum("ij,ij->i", self._e2, qv)
            hits = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
            votes += int(np.count_nonzero(hits)) % 2
        return votes >= 2


def _point(p, field: str = "p") -> np.ndarray:
    a = np.asarray(p, dtype=float)
    if a.shape != (3,):
        raise ShapeError(f"{field}: expected a position of shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ShapeError(f"{field}: must be finite, got {a.tolist()}")
    return a


def _radius(radius) -> float:
    r = float(radius)
    if not (math.isfinite(r) and r > 0):
        raise ShapeError(f"radius: must be a finite number > 0 [m], got {radius!r}")
    return r


class FclWorld:
    """FCL collision objects for the true shapes of a station, in an AABB-tree broad phase.

    The station is static: objects are built and the tree balanced once. Every query is a
    broad-phase traversal that runs the narrow phase only for bodies whose AABB is nearer than
    the best distance found so far, so its cost grows with the number of *nearby* bodies, not
    with the size of the station.
    """

    def __init__(self, station: Station):
        if not isinstance(station, Station):
            raise TypeError(f"station: expected a qpmpc Station, got {type(station).__name__}")
        self.station = station
        self._names = tuple(b.name for b in station.bodies)
        self._geoms = []
        self._objects = []
        #: body index -> _ClosedMesh (watertight) or None, for the mesh bodies (see module notes)
        self._meshes = {}
        for body in station.bodies:
            if hasattr(body.shape, "vertices") and hasattr(body.shape, "faces"):
                self._meshes[len(self._geoms)] = _ClosedMesh(body) if getattr(body.shape, "watertight", False) else None
            g = fcl_geometry(body.shape)
            o = fcl.CollisionObject(g, fcl.Transform(np.array(body.rotation), np.array(body.center)))
            self._geoms.append(g)
            self._objects.append(o)
        # The callback gets fresh Python wrappers of the objects; the geometry reported in a
        # distance result is the original Python object, so it identifies the body.
        self._index = {id(g): i for i, g in enumerate(self._geoms)}
        self._manager = fcl.DynamicAABBTreeCollisionManager()
        self._manager.registerObjects(self._objects)
        self._manager.setup()
        self.narrow_calls = 0  #: narrow-phase (body, sphere) pairs evaluated so far

    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    # ---- one sphere ---------------------------------------------------------------------------
    def clearance(self, p, radius: float) -> Clearance:
        """Distance [m] from the surface of the sphere (centre ``p`` in S, ``radius``) to the
        nearest body, negative by the penetration depth when they overlap, and its name.

        Raises:
            ShapeError: ``p`` is not a finite 3-vector or ``radius`` is not finite and > 0.
        """
        return self._clearance(_point(p), _radius(radius))

    def _clearance(self, p: np.ndarray, r: float) -> Clearance:
        query = fcl.CollisionObject(fcl.Sphere(r), fcl.Transform(p))
        best = [math.inf, -1]

        def callback(body_obj, query_obj, _data):
            d, i = self._pair(body_obj, query_obj)
            if i in self._meshes:
                d = self._mesh_clearance(body_obj, i, p, r)
            if d < best[0]:
                best[0], best[1] = d, i
            return False, max(best[0], _PRUNE_FLOOR)

        self._manager.distance(query, None, callback)
        if best[1] < 0:  # cannot happen with a non-empty station; never hide it
            raise RuntimeError("FCL broad phase visited no body")
        return Clearance(float(best[0]), self._names[best[1]])

    def _pair(self, body_obj, query_obj) -> tuple[float, int]:
        """Narrow phase for one body: exact separation, or minus the exact penetration depth."""
        self.narrow_calls += 1
        res = fcl.DistanceResult()  # fresh: FCL results keep the smallest value ever seen
        d = fcl.distance(body_obj, query_obj, _DISTANCE_REQUEST, res)
        i = self._index.get(id(res.o1), self._index.get(id(res.o2), -1))
        if d > 0:
            return float(d), i
        cres = fcl.CollisionResult()
        fcl.collide(body_obj, query_obj, fcl.CollisionRequest(num_max_contacts=4, enable_contact=True), cres)
        depth = max((c.penetration_depth for c in cres.contacts), default=0.0)
        if i < 0 and cres.contacts:
            c = cres.contacts[0]
            i = self._index.get(id(c.o1), self._index.get(id(c.o2), -1))
        return -float(depth), i

    def _mesh_clearance(self, body_obj, i: int, p: np.ndarray, r: float) -> float:
        """A mesh body's clearance, signed by containment: the centre's exact distance to the faces
        (FCL, a point query) minus ``r``, or, with the centre inside a closed mesh, minus that
        distance plus ``r`` (FCL's own sphere-mesh penetration depths are per triangle, not the
        separating depth)."""
        self.narrow_calls += 1
        res = fcl.DistanceResult()
        dc = float(fcl.distance(body_obj, fcl.CollisionObject(fcl.Sphere(_POINT_RADIUS), fcl.Transform(p)),
                                _DISTANCE_REQUEST, res)) + _POINT_RADIUS
        dc = max(dc, 0.0)
        closed = self._meshes[i]
        if closed is not None and closed.contains(p):
            return -(dc + r)
        return dc - r

    def normal(self, p, radius: float, *, step: float = 1e-4) -> np.ndarray:
        """Outward unit normal at ``p``: the gradient of :meth:`clearance` (central differences of
        the exact distances, ``step`` [m]), pointing away from the nearest body. On a ridge of the
        distance field (equidistant from two faces) it is one of the valid directions."""
        p = _point(p)
        r = _radius(radius)
        g = np.empty(3)
        for k in range(3):
            e = np.zeros(3)
            e[k] = step
            g[k] = self._clearance(p + e, r).distance - self._clearance(p - e, r).distance
        n = float(np.linalg.norm(g))
        if not n > 0:  # flat spot of the field (centre of a symmetric body): any way out
            return np.array([0.0, 0.0, 1.0])
        return g / n

    # ---- a sphere moved along a polyline --------------------------------------------------------
    def swept_clearance(self, points, radius: float, *, spacing: float | None = None,
                        exact_below: float = 1.0) -> SweptClearance:
        r"""Smallest clearance of the sphere moved along the polyline ``points`` (``(K, 3)``, S).

        Sphere centres are sampled by arc length at a spacing ``h <= spacing`` (default
        ``radius / 4``), both ends included. Between two samples the true sweep can come closer
        than the samples by at most :math:`\sqrt{(\rho + c)^2 + h^2/4} - (\rho + c)` at
        clearance ``c >= 0`` (a corner or an edge between the two samples; 0 beside a flat
        face): 2.3 mm at ``c = 0`` for the default spacing and the 0.3 m vehicle. Once the sweep
        overlaps a body (``c < 0``) only the Lipschitz bound ``h / 2`` holds for the depth.

        Far from everything the sampling skips ahead: clearance is 1-Lipschitz in the centre
        position, so after a sample of clearance ``d > exact_below + h`` the next sample is taken
        ``d - exact_below`` further on and the skipped stretch between samples ``d_a`` and
        ``d_b`` is credited with the lower bound :math:`(d_a + d_b - L)/2` only. Reported
        values below ``exact_below`` are therefore as accurate as the dense sampling; larger
        ones are lower bounds.

        Raises:
            ShapeError: ``points`` is not a finite ``(K, 3)`` array with K >= 1, or the radius,
                spacing or ``exact_below`` is not a finite positive number.
        """
        pts = _points(points)
        r = _radius(radius)
        h = r / 4.0 if spacing is None else float(spacing)
        if not (math.isfinite(h) and h > 0):
            raise ShapeError(f"spacing: must be a finite number > 0 [m], got {spacing!r}")
        eb = float(exact_below)
        if not (math.isfinite(eb) and eb > 0):
            raise ShapeError(f"exact_below: must be a finite number > 0 [m], got {exact_below!r}")

        seg = np.diff(pts, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        total = float(cum[-1])

        n_seg = len(seg_len)
        cum_l, len_l = cum.tolist(), seg_len.tolist()  # Python floats: the same values, cheaper to index

        def at(s: float) -> np.ndarray:
            # the segment of arc length s: searchsorted(cum, s, "right") - 1, clipped to the segments
            k = min(max(bisect.bisect_right(cum_l, s) - 1, 0), n_seg - 1) if n_seg else 0
            if not n_seg or len_l[k] == 0.0:
                return pts[min(k, len(pts) - 1)]
            return pts[k] + seg[k] * ((s - cum_l[k]) / len_l[k])

        # Samples go by arc length, not by vertex: a plan's knots are often much closer than h,
        # and the clearance is 1-Lipschitz along the path whatever its corners.
        best = (math.inf, "", pts[0], 0.0)
        s, n = 0.0, 0
        prev = None  # (s, d) of the previous sample
        while True:
            p = at(s)
            c = self._clearance(p, r)
            n += 1
            if c.distance < best[0]:
                best = (c.distance, c.body, p, s)
            if prev is not None and s - prev[0] > h * (1 + 1e-9):
                bound = 0.5 * (prev[1] + c.distance - (s - prev[0]))
                if bound < best[0]:
                    best = (bound, c.body, p, s)
            prev = (s, c.distance)
            if s >= total:
                break
            s = min(s + (h if c.distance < eb + h else c.distance - eb), total)
        return SweptClearance(float(best[0]), best[1], np.array(best[2], dtype=float), float(best[3]), n)


def _points(points) -> np.ndarray:
    a = np.asarray(points, dtype=float)
    if a.ndim == 1 and a.shape == (3,):
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1:
        raise ShapeError(f"points: expected an array of shape (K, 3) with K >= 1, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ShapeError("points: must be finite")
    return a
