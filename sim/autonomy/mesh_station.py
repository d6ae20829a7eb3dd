"""A station-like mesh built in code, and the reader of station files with ``shape: mesh`` bodies.

:func:`build_station_meshes` makes a small outpost from trimesh primitives (nothing downloaded):
a spherical **node**, two pressurised **modules** as solids of revolution (a cylinder with conical
ends and narrow docking necks, so they are not convex), a **truss** (a long box) with two
**radiators** (thin boxes) beside it and a **solar array** pair at its far end. Each body is its own
STL file. :func:`write_mesh_station` writes them with a station file whose keep-out ellipsoids come
from :mod:`sim.autonomy.keepouts` (several per non-convex module), and a mission that inspects one
module (``python -m sim.autonomy.mesh_station missions/mesh_station``).

:func:`load_station_with_meshes` reads such a station file (until the main loader reads meshes):
every problem becomes the contract's error line via :class:`sim.files.InputError`.
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np

from qpmpc.errors import InvalidModelError, QpmpcError
from qpmpc.station import Body, Box, Capsule, Cylinder, Ellipsoid, Sphere, Station

from .keepouts import balls_inside, mesh_keep_outs, volume_report
from .meshbody import MeshBody, load_mesh_file

IDENTITY = [0.0, 0.0, 0.0, 1.0]
#: local z (the revolve axis) onto S x / S -x
Z_TO_X = [0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)]
TARGET = "HAB_A"


def _module_profile(radius: float, length: float, neck: float = 0.7, cone: float = 0.7, neck_len: float = 0.5):
    """(r, z) profile of a module along local z: a neck, a cone up to ``radius``, the barrel, and
    the same at the other end; centred on z = 0, total length ``length``."""
    h = 0.5 * length
    return np.array([[0.0, -h], [neck, -h], [neck, -h + neck_len], [radius, -h + neck_len + cone],
                     [radius, h - neck_len - cone], [neck, h - neck_len], [neck, h], [0.0, h]])


def star_prism(polygon, center, thickness: float):
    """A watertight prism: the simple polygon ``polygon`` (``(k, 2)`` in local y-z, counter-clockwise,
    star-shaped about ``center``) extruded along local x by ``thickness`` (centred on x = 0)."""
    import trimesh

    poly = np.asarray(polygon, float)
    k = len(poly)
    h = 0.5 * thickness
    # vertices: polygon at x = -h, at x = +h, then the two cap centres
    V = np.vstack([np.column_stack([np.full(k, -h), poly]), np.column_stack([np.full(k, h), poly]),
                   [[-h, *center], [h, *center]]])
    c0, c1 = 2 * k, 2 * k + 1
    F = []
    for i in range(k):
        j = (i + 1) % k
        F.append([c1, k + i, k + j])          # +x cap (counter-clockwise seen from +x)
        F.append([c0, j, i])                  # -x cap
        F.append([i, j, k + j])               # side
        F.append([i, k + j, k + i])
    m = trimesh.Trimesh(V, np.array(F), process=False)
    if m.volume < 0:
        m.invert()
    return m


def _t_truss(stem: float = 9.0, span: float = 12.0, width: float = 0.8):
    """A T-shaped truss in the local y-z plane: a stem up local z and a cross-beam along y on top."""
    w = 0.5 * width
    top = stem + width
    poly = [[-w, 0.0], [w, 0.0], [w, stem], [0.5 * span, stem], [0.5 * span, top], [-0.5 * span, top],
            [-0.5 * span, stem], [-w, stem]]
    return star_prism(poly, [0.0, stem + w], width)


def build_station_meshes() -> dict:
    """``{name: (trimesh.Trimesh in its local frame, center in S, q scalar last)}``."""
    import trimesh

    def revolve(profile):
        return trimesh.creation.revolve(profile, sections=32)

    return {
        "NODE": (trimesh.creation.icosphere(subdivisions=2, radius=1.6), [0.0, 0.0, 0.0], IDENTITY),
        # modules along +x and -x, 0.5 m from the node (a docking gap, as at the built-in Gateway)
        TARGET: (revolve(_module_profile(2.0, 8.0)), [1.6 + 0.5 + 4.0, 0.0, 0.0], Z_TO_X),
        "LAB_B": (revolve(_module_profile(1.7, 6.0)), [-(1.6 + 0.5 + 3.0), 0.0, 0.0], Z_TO_X),
        # a T-shaped truss rises from the node along +z (not convex: several keep-outs); radiators
        # beside its stem, solar arrays beyond the ends of its cross-beam
        "TRUSS": (_t_truss(), [0.0, 0.0, 1.6 + 0.5], IDENTITY),
        "RADIATOR_P": (trimesh.creation.box(extents=[3.0, 0.05, 4.0]), [0.0, -1.5, 6.5], IDENTITY),
        "RADIATOR_S": (trimesh.creation.box(extents=[3.0, 0.05, 4.0]), [0.0, 1.5, 6.5], IDENTITY),
        "ARRAY_P": (trimesh.creation.box(extents=[2.5, 6.0, 0.05]), [0.0, -9.4, 11.5], IDENTITY),
        "ARRAY_S": (trimesh.creation.box(extents=[2.5, 6.0, 0.05]), [0.0, 9.4, 11.5], IDENTITY),
    }


def _fmt(v) -> str:
    return "[" + ", ".join(f"{float(x):.10g}" for x in v) + "]"


def write_mesh_station(folder: str, radius: float = 0.3, seed: int = 0) -> tuple[str, dict]:
    """Write the meshes (STL), ``station.yaml`` with derived keep-outs and return (station path,
    ``{body: (ellipsoid count, CoACD parts, volume added over the grown mesh)}``)."""
    os.makedirs(folder, exist_ok=True)
    lines = ["# A station-like outpost built in code by sim/autonomy/mesh_station.py (no downloads):",
             "# a node, two modules (solids of revolution with docking necks), a truss, two radiators",
             "# and two solar arrays, each an STL mesh beside this file. NOT a real station.",
             f"# keep_out: conservative ellipsoids from sim/autonomy/keepouts.py for a vehicle radius of {radius} m",
             f"# (CoACD seed {seed}; every face grown by the radius lies inside one of its body's ellipsoids):"]
    info = {}
    body_lines = []
    for name, (tm, center, q) in build_station_meshes().items():
        file = f"{name.lower()}.stl"
        tm.export(os.path.join(folder, file))
        shape = load_mesh_file(os.path.join(folder, file))  # what a reader of the file will see
        keep = mesh_keep_outs(shape, radius, seed=seed)
        rep = volume_report(shape, keep, samples=40_000, seed=seed)
        info[name] = (len(keep.ellipsoids), keep.parts, rep.added_fraction)
        lines.append(f"#   {name}: {len(keep.ellipsoids)} ellipsoid(s) from {keep.parts} CoACD part(s); they add "
                     f"{100 * rep.added_fraction:.0f}% volume over the mesh grown by {radius} m "
                     f"({rep.grown_m3:.2f} m^3; Monte Carlo, {rep.samples} samples)")
        body_lines += [f"  - name: {name}", "    shape: mesh", f"    file: {file}", f"    center: {_fmt(center)}",
                  f"    q: {_fmt(q)}", "    keep_out:"]
        for e in keep.placed(center, q):
            # 10 significant digits move the centre and axes by < 1e-8 m: widen by more than that
            a = e.semi_axes * (1 + 1e-7) + 1e-7
            body_lines.append(f"      - {{center: {_fmt(e.center)}, semi_axes: {_fmt(a)}, q: {_fmt(e.q)}}}")
    lines += ["name: mesh-outpost", "bodies:"] + body_lines
    path = os.path.join(folder, "station.yaml")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return path, info


# --------------------------------------------------------------------------------------------
# Reading a station file with mesh bodies
# --------------------------------------------------------------------------------------------

_PRIMITIVES = {"sphere": (Sphere, ("radius",)), "cylinder": (Cylinder, ("radius", "length")),
               "capsule": (Capsule, ("radius", "length")), "box": (Box, ("size",))}


def _ellipsoids(value, field: str) -> list[Ellipsoid]:
    items = value if isinstance(value, list) else [value]
    if not items:
        raise InvalidModelError(field, "expected one ellipsoid or a non-empty list of them")
    out = []
    for i, e in enumerate(items):
        f = f"{field}[{i}]" if isinstance(value, list) else field
        if not isinstance(e, dict):
            raise InvalidModelError(f, f"expected a mapping with center, semi_axes and q, got {type(e).__name__}")
        unknown = sorted(set(e) - {"center", "semi_axes", "q"})
        if unknown:
            raise InvalidModelError(f, f"unknown key(s) {unknown}")
        if "center" not in e or "semi_axes" not in e:
            raise InvalidModelError(f, "needs center and semi_axes")
        try:
            out.append(Ellipsoid(e["center"], e["semi_axes"], e.get("q", IDENTITY)))
        except InvalidModelError as exc:
            raise exc.prefixed(f) from None
    return out


def mesh_body_from(b: dict, base_dir: str, grow: float, seed: int = 0) -> MeshBody:
    """A :class:`MeshBody` from one ``shape: mesh`` body mapping of a station file; given keep-outs
    must hold every face grown by ``grow`` (else an error), absent ones are derived."""
    unknown = sorted(set(b) - {"name", "shape", "file", "center", "q", "scale", "keep_out"})
    if unknown:
        raise InvalidModelError("", f"unknown key(s) {unknown} for a mesh body")
    for k in ("name", "file", "center"):
        if k not in b:
            raise InvalidModelError(k, "missing (a mesh body needs name, file and center)")
    if not isinstance(b["file"], str) or not b["file"]:
        raise InvalidModelError("file", f"expected a file name, got {b['file']!r}")
    shape = load_mesh_file(os.path.normpath(os.path.join(base_dir, b["file"])), b.get("scale", 1.0))
    center = np.asarray(b["center"], dtype=float) if isinstance(b["center"], list) else b["center"]
    q = b.get("q", IDENTITY)
    if "keep_out" in b:
        kos = _ellipsoids(b["keep_out"], "keep_out")
        body = MeshBody(b["name"], shape, center, q, kos[0], tuple(kos))
        V = shape.vertices @ body.rotation.T + body.center
        held = np.stack([balls_inside(e, V, grow) for e in kos])[:, shape.faces].all(axis=2).any(axis=0)
        if not held.all():
            raise InvalidModelError("keep_out", f"{int((~held).sum())} of {len(held)} mesh faces grown by the vehicle "
                                                f"radius {grow} m are not inside one keep-out ellipsoid; remove keep_out "
                                                "to derive conservative ones")
        return body
    body = MeshBody(b["name"], shape, center, q, Ellipsoid(center, np.ones(3), IDENTITY))
    kos = mesh_keep_outs(shape, grow, seed=seed).placed(body.center, body.q)
    return MeshBody(b["name"], shape, body.center, body.q, kos[0], kos)


def load_station_with_meshes(path, grow: float, doc: dict | None = None, display: str | None = None,
                             base_dir: str | None = None) -> Station:
    """A :class:`qpmpc.Station` from a station file whose bodies may be ``shape: mesh``.

    Args:
        path: the station file (read unless ``doc`` is given).
        grow: the vehicle radius [m] the keep-outs must hold.
        doc: the file's parsed document, when the caller has read it already.
        display: the file's name in error lines (default ``path``).
        base_dir: where mesh ``file`` names are relative to (default: the station file's folder).

    Raises:
        sim.files.InputError: every problem, one line each.
    """
    from qpmpc.station import keep_out_shortfall
    from sim.files import InputError, Problem, derive_keep_out, read_yaml
    from sim.files._load import KEEP_OUT_TOLERANCE

    if doc is None:
        doc = read_yaml(path)
    base_dir = os.path.dirname(os.fspath(path)) if base_dir is None else base_dir
    path = display or os.fspath(path)
    problems = []
    if not isinstance(doc, dict) or set(doc) - {"name", "bodies"} or "bodies" not in doc or "name" not in doc:
        raise InputError([Problem(path, "(top level)", "expected a mapping with exactly `name` and `bodies`")])
    if not isinstance(doc["bodies"], list) or not doc["bodies"]:
        raise InputError([Problem(path, "bodies", "expected a non-empty list of bodies")])
    bodies = []
    for i, b in enumerate(doc["bodies"]):
        field = f"bodies[{i}]"
        try:
            if not isinstance(b, dict):
                raise InvalidModelError("", f"expected a mapping, got {type(b).__name__}")
            kind = b.get("shape")
            if kind == "mesh":
                bodies.append(mesh_body_from(b, base_dir, grow))
                continue
            if kind not in _PRIMITIVES:
                raise InvalidModelError("shape", f"expected one of mesh, {', '.join(_PRIMITIVES)}, got {kind!r}")
            cls, keys = _PRIMITIVES[kind]
            unknown = sorted(set(b) - {"name", "shape", "center", "q", "keep_out", *keys})
            if unknown:
                raise InvalidModelError("", f"unknown key(s) {unknown}")
            shape = cls(*(b[k] for k in keys))
            center, q = b["center"], b.get("q", IDENTITY)
            if "keep_out" in b:
                ko = _ellipsoids(b["keep_out"], "keep_out")[0]
                # the same exact check as sim.files applies to a primitive's given keep-out
                short, where = keep_out_shortfall(shape, center, q, ko, grow)
                if short > KEEP_OUT_TOLERANCE * (1.0 + float(np.max(ko.semi_axes))):
                    raise InvalidModelError("keep_out", f"does not enclose body '{b['name']}' grown by the vehicle radius "
                                            f"{grow:g} m: the grown {kind} reaches {short:.4g} m outside it (near "
                                            f"[{', '.join(f'{x:.3f}' for x in where)}] in S); enlarge it, or leave "
                                            "`keep_out` out to have one derived")
            else:
                ko = derive_keep_out(shape, center, q, grow)
            bodies.append(Body(b["name"], shape, center, q, ko))
        except InvalidModelError as exc:
            problems.append(Problem(path, exc.prefixed(field).field, exc.problem))
        except (KeyError, TypeError, ValueError) as exc:
            problems.append(Problem(path, field, f"{type(exc).__name__}: {exc}"))
    if problems:
        raise InputError(problems)
    try:
        return Station(str(doc["name"]), tuple(bodies))
    except QpmpcError as exc:
        raise InputError([Problem(path, getattr(exc, "field", "bodies"), getattr(exc, "problem", str(exc)))]) from None


def main(argv=None) -> int:
    folder = (argv or sys.argv[1:] or [os.path.join("missions", "mesh_station")])[0]
    path, info = write_mesh_station(folder)
    for name, (n, parts, added) in info.items():
        print(f"{name}: {n} keep-out ellipsoid(s) from {parts} CoACD part(s), {100 * added:.0f}% volume added "
              "over the grown mesh")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
