"""Triangle-mesh station bodies: the true shape of a ``shape: mesh`` body.

A :class:`MeshShape` holds the mesh in its body-local frame (already multiplied by the file's
``scale``); :class:`qpmpc.station.Body` places it in S with ``center`` and ``q`` exactly as for the
primitive shapes. Files are read with trimesh (STL, OBJ, PLY) and checked here: finite vertices,
face indices in range, no degenerate (zero-area) faces, a size between :data:`MIN_EXTENT_M` and
:data:`MAX_EXTENT_M` and at most :data:`MAX_FACES` faces. A mesh need not be watertight (a
non-watertight mesh is accepted and flagged by :attr:`MeshShape.watertight`): collision and
clearance are judged against its triangles.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass

import numpy as np

from qpmpc.errors import InvalidModelError

#: largest number of triangles a mesh body may have (FCL, the ray caster and CoACD stay fast)
MAX_FACES = 200_000
#: smallest and largest bounding-box diagonal of a mesh body [m] after ``scale``
MIN_EXTENT_M = 1e-2
MAX_EXTENT_M = 1e3
#: a face whose area is below this fraction of ``extent^2`` counts as degenerate
DEGENERATE_AREA_FRACTION = 1e-12
MESH_SUFFIXES = (".stl", ".obj", ".ply")


@dataclass(frozen=True, eq=False)
class MeshShape:
    """A triangle mesh in the body-local frame [m].

    Attributes:
        vertices: ``(n, 3)`` float array, local frame [m] (scale applied).
        faces: ``(m, 3)`` int array of vertex indices, counter-clockwise seen from outside.
        file: the file it came from ('' when built in code), for messages and the MuJoCo asset.
        watertight: (derived) every edge is shared by exactly two triangles.
    """

    vertices: np.ndarray
    faces: np.ndarray
    file: str = ""

    def __post_init__(self):
        v = np.asarray(self.vertices, dtype=float)
        f = np.asarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise InvalidModelError("file", f"a mesh needs at least 4 vertices as an (n, 3) array, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise InvalidModelError("file", "mesh vertices must be finite (found NaN or inf)")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
            raise InvalidModelError("file", f"a mesh needs at least 4 triangles as an (m, 3) array, got shape {f.shape}")
        if not np.issubdtype(f.dtype, np.integer):
            raise InvalidModelError("file", f"mesh face indices must be integers, got {f.dtype}")
        if f.min() < 0 or f.max() >= len(v):
            raise InvalidModelError("file", f"mesh face indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]")
        if len(f) > MAX_FACES:
            raise InvalidModelError("file", f"a mesh may have at most {MAX_FACES} triangles, got {len(f)}")
        ext = float(np.linalg.norm(v.max(0) - v.min(0)))
        if not MIN_EXTENT_M <= ext <= MAX_EXTENT_M:
            raise InvalidModelError("scale", f"the mesh's bounding-box diagonal is {ext:.6g} m, expected "
                                             f"{MIN_EXTENT_M} to {MAX_EXTENT_M} m (check `scale` and the file's units)")
        tri = v[f]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        bad = np.flatnonzero(area <= DEGENERATE_AREA_FRACTION * ext * ext)
        if len(bad):
            raise InvalidModelError("file", f"{len(bad)} degenerate (zero-area) triangle(s), first at face {int(bad[0])}")
        edges = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _, count = np.unique(edges, axis=0, return_counts=True)
        object.__setattr__(self, "watertight", bool(np.all(count == 2)))
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f.astype(np.int64))
        v.setflags(write=False)
        self.faces.setflags(write=False)

    @property
    def triangles(self) -> np.ndarray:
        """``(m, 3, 3)`` triangle corners in the local frame [m]."""
        return self.vertices[self.faces]

    @property
    def digest(self) -> str:
        """SHA-256 of the vertex and face arrays: the key of cached decompositions."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.vertices).tobytes())
        h.update(np.ascontiguousarray(self.faces).tobytes())
        return h.hexdigest()

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def load_mesh_file(path: str, scale: float = 1.0) -> MeshShape:
    """Read an STL, OBJ or PLY file into a :class:`MeshShape` (vertices multiplied by ``scale``).

    Raises:
        InvalidModelError: the file is missing, of an unknown type, unreadable, or fails the checks
            of :class:`MeshShape` (field ``file`` or ``scale``).
    """
    import trimesh

    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not np.isfinite(scale) or scale <= 0:
        raise InvalidModelError("scale", f"expected a finite number > 0, got {scale!r}")
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in MESH_SUFFIXES:
        raise InvalidModelError("file", f"expected an {', '.join(s[1:].upper() for s in MESH_SUFFIXES)} file, got {path!r}")
    if not os.path.isfile(path):
        raise InvalidModelError("file", f"no such file: {path}")
    try:
        m = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds on a broken file; each is bad input
        raise InvalidModelError("file", f"cannot read {path} as a mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise InvalidModelError("file", f"{path} holds no triangles")
    # merge the duplicated corners of STL files so the shape is one connected surface
    m.merge_vertices()
    return MeshShape(np.asarray(m.vertices) * float(scale), np.asarray(m.faces), path)


def world_vertices(shape: MeshShape, center, q) -> np.ndarray:
    """The mesh's vertices in S [m] for a body at ``center`` with attitude ``q`` (scalar last)."""
    from qpmpc.rotation import quat_to_rot

    return shape.vertices @ quat_to_rot(np.asarray(q, float)).T + np.asarray(center, float)


# --------------------------------------------------------------------------------------------
# A station body whose true shape is a mesh
# --------------------------------------------------------------------------------------------

from qpmpc.station import Body, Ellipsoid


@dataclass(frozen=True, eq=False)
class MeshBody(Body):
    """A :class:`qpmpc.station.Body` whose shape is a :class:`MeshShape`, with one or several
    keep-out ellipsoids in S (``keep_out`` is the first of ``keep_outs``)."""

    keep_outs: tuple = ()

    def __post_init__(self):
        from qpmpc._checks import finite_vector, unit_quaternion

        if not isinstance(self.name, str) or not self.name:
            raise InvalidModelError("name", f"expected a non-empty string, got {self.name!r}")
        if not isinstance(self.shape, MeshShape):
            raise InvalidModelError("shape", f"expected a MeshShape, got {type(self.shape).__name__}")
        kos = tuple(self.keep_outs) or (self.keep_out,)
        for i, e in enumerate(kos):
            if not isinstance(e, Ellipsoid):
                raise InvalidModelError(f"keep_out[{i}]", f"expected an Ellipsoid, got {type(e).__name__}")
        object.__setattr__(self, "keep_outs", kos)
        object.__setattr__(self, "keep_out", kos[0])
        object.__setattr__(self, "center", finite_vector("center", self.center, 3))
        object.__setattr__(self, "q", unit_quaternion("q", self.q))

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """Distance [m] from points ``p`` (``(..., 3)`` in S) to the mesh surface, negative inside
        (inside judged by ray parity; meaningful for a closed mesh)."""
        from .raycast import inside_mesh

        p = np.asarray(p, dtype=float)
        local = (p.reshape(-1, 3) - self.center) @ self.rotation
        d = mesh_distance(self.shape, local)
        if self.shape.watertight:
            d = np.where(inside_mesh(self.shape, local), -d, d)
        return d.reshape(p.shape[:-1])


def body_keep_outs(body: Body) -> tuple:
    """Every keep-out ellipsoid of a body (several for a mesh body)."""
    return tuple(getattr(body, "keep_outs", ())) or (body.keep_out,)


def mesh_distance(shape: MeshShape, x: np.ndarray, chunk: int = 2_000_000) -> np.ndarray:
    """Exact unsigned distance [m] from local points ``x`` (``(n, 3)``) to the mesh's triangles.

    Triangles are visited by clusters (:func:`sim.autonomy.raycast._leaves`); a cluster is skipped
    for the points whose distance to its bounding box exceeds the best distance found so far."""
    from .raycast import _leaves

    x = np.asarray(x, float)
    best = np.full(len(x), np.inf)
    for tri_idx, lo, hi in sorted(_leaves(shape), key=lambda L: -len(L[0])):
        box = np.linalg.norm(np.maximum(np.maximum(lo - x, x - hi), 0.0), axis=1)
        need = np.flatnonzero(box < best)
        if len(need):
            best[need] = np.minimum(best[need], _triangles_distance(shape.triangles[tri_idx], x[need], chunk))
    return best


def _triangles_distance(T: np.ndarray, x: np.ndarray, chunk: int) -> np.ndarray:
    """Distance from points ``x`` to the nearest of triangles ``T`` (closest point on a triangle by
    Ericson's region tests, vectorized over points x triangles)."""
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    ab, ac = b - a, c - a
    out = np.empty(len(x))
    step = max(1, chunk // len(T))
    for s in range(0, len(x), step):
        P = x[s:s + step, None, :]
        ap = P - a
        d1, d2 = np.sum(ab * ap, -1), np.sum(ac * ap, -1)
        bp = P - b
        d3, d4 = np.sum(ab * bp, -1), np.sum(ac * bp, -1)
        cp = P - c
        d5, d6 = np.sum(ab * cp, -1), np.sum(ac * cp, -1)
        va = d3 * d6 - d5 * d4
        vb = d5 * d2 - d1 * d6
        vc = d1 * d4 - d3 * d2
        with np.errstate(divide="ignore", invalid="ignore"):
            den = 1.0 / (va + vb + vc)
            v = vb * den
            w = vc * den
            # default: interior of the face
            q = a + ab * v[..., None] + ac * w[..., None]
            # edges
            t_ab = d1 / (d1 - d3)
            e_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
            t_ac = d2 / (d2 - d6)
            e_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
            t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            e_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        q = np.where(e_bc[..., None], b + (c - b) * t_bc[..., None], q)
        q = np.where(e_ac[..., None], a + ac * t_ac[..., None], q)
        q = np.where(e_ab[..., None], a + ab * t_ab[..., None], q)
        # vertices (tested last so they win)
        q = np.where(((d6 >= 0) & (d5 <= d6))[..., None], np.broadcast_to(c, q.shape), q)
        q = np.where(((d3 >= 0) & (d4 <= d3))[..., None], np.broadcast_to(b, q.shape), q)
        q = np.where(((d1 <= 0) & (d2 <= 0))[..., None], np.broadcast_to(a, q.shape), q)
        out[s:s + step] = np.sqrt(np.min(np.sum((P - q) ** 2, -1), axis=1))
    return out
