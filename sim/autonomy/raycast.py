"""Segment and ray tests against the true geometry of station bodies.

Primitives (sphere, cylinder, capsule, box of :mod:`qpmpc.station`) are intersected analytically
in their local frame: each is convex, so a ray meets it in one parameter interval
``[t_in, t_out]`` (the capsule is the union of a cylinder and two spheres). Meshes
(:class:`sim.autonomy.meshbody.MeshShape`) use the Moller-Trumbore ray/triangle test, vectorized
over rays and triangles in chunks, after a bounding-box slab test. No embree or rtree is needed.
"""

from __future__ import annotations

import numpy as np

from qpmpc.station import Body, Box, Capsule, Cylinder, Sphere

from .meshbody import MeshShape

_CHUNK = 4_000_000  # rays x triangles per Moller-Trumbore batch (memory bound)


def _sphere_interval(o, d, radius, center=None):
    oc = o if center is None else o - center
    b = np.sum(oc * d, axis=1)
    c = np.sum(oc * oc, axis=1) - radius * radius
    a = np.sum(d * d, axis=1)
    disc = b * b - a * c
    ok = disc >= 0
    s = np.sqrt(np.maximum(disc, 0.0))
    return (-b - s) / a, (-b + s) / a, ok


def _slab(o, d, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (lo - o) * inv
        t2 = (hi - o) * inv
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    # a ray parallel to a slab: inside it for all t, or never
    par = d == 0
    inside = (o >= lo) & (o <= hi)
    tmin = np.where(par, np.where(inside, -np.inf, np.inf), tmin)
    tmax = np.where(par, np.where(inside, np.inf, -np.inf), tmax)
    t_in = np.max(tmin, axis=1)
    t_out = np.min(tmax, axis=1)
    return t_in, t_out, t_in <= t_out


def _cylinder_interval(o, d, radius, half):
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - radius * radius
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.sqrt(np.maximum(disc, 0.0))
        r_in = np.where(a > 0, (-b - s) / a, np.where(c <= 0, -np.inf, np.inf))
        r_out = np.where(a > 0, (-b + s) / a, np.where(c <= 0, np.inf, -np.inf))
    ok_r = np.where(a > 0, disc >= 0, c <= 0)
    z_in, z_out, ok_z = _slab(o[:, 2:3], d[:, 2:3], np.array([-half]), np.array([half]))
    t_in = np.maximum(r_in, z_in)
    t_out = np.minimum(r_out, z_out)
    return t_in, t_out, ok_r & ok_z & (t_in <= t_out)


def _primitive_hits(shape, o, d, t0, t1):
    """Whether the local rays ``o + t d`` meet the solid for some ``t`` in ``(t0, t1)``."""
    def overlap(t_in, t_out, ok):
        return ok & (t_in < t1) & (t_out > t0)

    if isinstance(shape, Sphere):
        return overlap(*_sphere_interval(o, d, shape.radius))
    if isinstance(shape, Box):
        h = 0.5 * shape.size
        return overlap(*_slab(o, d, -h, h))
    if isinstance(shape, Cylinder):
        return overlap(*_cylinder_interval(o, d, shape.radius, 0.5 * shape.length))
    if isinstance(shape, Capsule):
        h = 0.5 * shape.length
        hit = overlap(*_cylinder_interval(o, d, shape.radius, h))
        for zc in (-h, h):
            hit |= overlap(*_sphere_interval(o, d, shape.radius, np.array([0.0, 0.0, zc])))
        return hit
    raise TypeError(f"unknown shape {type(shape).__name__}")


_LEAF = 48          # triangles per leaf of the ray caster's box hierarchy
_leaves_cache: dict = {}


def _leaves(shape: MeshShape):
    """Triangle clusters of at most ``_LEAF`` triangles (median splits along the longest axis of
    the centroids) and their bounding boxes: a flat, one-level bounding-volume hierarchy."""
    hit = _leaves_cache.get(id(shape))
    if hit is not None and hit[0] is shape:
        return hit[1]
    T = shape.triangles
    cen = T.mean(axis=1)
    out, stack = [], [np.arange(len(T))]
    while stack:
        idx = stack.pop()
        if len(idx) <= _LEAF:
            tri = T[idx]
            out.append((idx, tri.min(axis=(0, 1)), tri.max(axis=(0, 1))))
            continue
        c = cen[idx]
        ax = int(np.argmax(c.max(0) - c.min(0)))
        order = idx[np.argsort(c[:, ax], kind="stable")]
        h = len(order) // 2
        stack += [order[:h], order[h:]]
    if len(_leaves_cache) > 256:
        _leaves_cache.clear()
    _leaves_cache[id(shape)] = (shape, out)
    return out


def mesh_ray_params(shape: MeshShape, o: np.ndarray, d: np.ndarray, t0: float | np.ndarray, t1: float | np.ndarray,
                    first: bool = True):
    """Moller-Trumbore on local rays: for each ray, the smallest hit parameter in ``(t0, t1)``
    (``inf`` when none) if ``first``, else the number of hits in that range. Rays are tested only
    against the triangle clusters whose bounding box they cross in that range."""
    n = len(o)
    t0 = np.broadcast_to(np.asarray(t0, float), (n,))
    t1 = np.broadcast_to(np.asarray(t1, float), (n,))
    out = np.full(n, np.inf) if first else np.zeros(n, int)
    lo, hi = shape.vertices.min(0), shape.vertices.max(0)
    pad = 1e-9 * float(np.linalg.norm(hi - lo))
    b_in, b_out, ok = _slab(o, d, lo - pad, hi + pad)
    cand = np.flatnonzero(ok & (b_in < t1) & (b_out > t0))
    if not len(cand):
        return out
    T = shape.triangles
    for tri_idx, blo, bhi in _leaves(shape):
        l_in, l_out, l_ok = _slab(o[cand], d[cand], blo - pad, bhi + pad)
        rays = cand[l_ok & (l_in < t1[cand]) & (l_out > t0[cand])]
        if not len(rays):
            continue
        Tl = T[tri_idx]
        v0, e1, e2 = Tl[:, 0], Tl[:, 1] - Tl[:, 0], Tl[:, 2] - Tl[:, 0]
        step = max(1, _CHUNK // len(Tl))
        for s in range(0, len(rays), step):
            idx = rays[s:s + step]
            O, D = o[idx][:, None, :], d[idx][:, None, :]
            p = np.cross(D, e2[None])
            det = np.sum(e1[None] * p, axis=2)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                tv = O - v0[None]
                u = np.sum(tv * p, axis=2) * inv
                qv = np.cross(tv, e1[None])
                v = np.sum(D * qv, axis=2) * inv
                t = np.sum(e2[None] * qv, axis=2) * inv
                hit = (np.abs(det) > 1e-15) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > t0[idx, None]) & (t < t1[idx, None])
            if first:
                out[idx] = np.minimum(out[idx], np.min(np.where(hit, t, np.inf), axis=1))
            else:
                out[idx] += hit.sum(axis=1)
    return out


def segments_blocked(body: Body, p0: np.ndarray, p1: np.ndarray, t0: float = 0.0) -> np.ndarray:
    """Whether each segment ``p0[i] -> p1[i]`` (in S) meets ``body``'s true shape at a parameter in
    ``(t0, 1)`` (``t0`` skips the start, e.g. a surface point the segment leaves from)."""
    p0 = np.atleast_2d(np.asarray(p0, float))
    p1 = np.broadcast_to(np.asarray(p1, float), p0.shape)
    R = body.rotation
    o = (p0 - body.center) @ R
    d = (p1 - p0) @ R
    if isinstance(body.shape, MeshShape):
        return np.isfinite(mesh_ray_params(body.shape, o, d, t0, 1.0))
    return _primitive_hits(body.shape, o, d, t0, 1.0)


def inside_mesh(shape: MeshShape, x: np.ndarray) -> np.ndarray:
    """Whether local points ``x`` are inside a closed mesh (parity of the crossings of a ray in a
    fixed, slightly skew direction so it misses edges and vertices of axis-aligned meshes)."""
    x = np.atleast_2d(np.asarray(x, float))
    d = np.array([1.0, 0.0123456789, 0.0234567891])
    far = 10.0 * float(np.linalg.norm(shape.vertices.max(0) - shape.vertices.min(0)) + 1.0)
    D = np.broadcast_to(d / np.linalg.norm(d) * far, x.shape)
    return mesh_ray_params(shape, x, np.ascontiguousarray(D), 0.0, 1.0, first=False) % 2 == 1
