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
    except Exception as exc:  # trimesh raises many kinds on a broken file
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
