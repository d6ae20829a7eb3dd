"""Area-weighted random sample points on a body's surface, with outward unit normals, in S.

Every sample stands for the same area ``A / n``, so a fraction of samples is a fraction of the
surface area. Primitives are sampled exactly on their analytic surfaces (sphere, cylinder side and
caps, capsule side and hemispheres, box faces); meshes per triangle, a triangle picked with
probability proportional to its area and a point uniform in it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qpmpc.station import Body, Box, Capsule, Cylinder, Sphere

from .meshbody import MeshShape


@dataclass(frozen=True)
class SurfaceSamples:
    """Sample points ``points`` (``(n, 3)`` in S [m]), outward unit ``normals`` and the body's total
    surface ``area`` [m^2]; each sample stands for ``area / n``."""

    points: np.ndarray
    normals: np.ndarray
    area: float


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def sample_mesh(shape: MeshShape, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-weighted points on a mesh (local frame) and the normals of their triangles.

    The normals follow the triangle winding; if the mesh's signed volume is negative (inward
    winding) they are flipped so they point out."""
    rng = np.random.default_rng(seed)
    T = shape.triangles
    cr = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    f = rng.choice(len(T), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    p = T[f, 0] + u[:, None] * (T[f, 1] - T[f, 0]) + v[:, None] * (T[f, 2] - T[f, 0])
    signed_volume = np.sum(np.einsum("ij,ij->i", T[:, 0], cr)) / 6.0
    nrm = _unit(cr[f]) * (1.0 if signed_volume >= 0 else -1.0)
    return p, nrm


def _shape_area(shape) -> float:
    if isinstance(shape, Sphere):
        return 4 * np.pi * shape.radius**2
    if isinstance(shape, Cylinder):
        return 2 * np.pi * shape.radius * shape.length + 2 * np.pi * shape.radius**2
    if isinstance(shape, Capsule):
        return 2 * np.pi * shape.radius * shape.length + 4 * np.pi * shape.radius**2
    if isinstance(shape, Box):
        lx, ly, lz = shape.size
        return 2 * (lx * ly + ly * lz + lz * lx)
    if isinstance(shape, MeshShape):
        T = shape.triangles
        return float(np.sum(0.5 * np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)))
    raise TypeError(f"unknown shape {type(shape).__name__}")


def _sample_local(shape, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(shape, Sphere):
        nrm = _unit(rng.normal(size=(n, 3)))
        return shape.radius * nrm, nrm
    if isinstance(shape, (Cylinder, Capsule)):
        r, L = shape.radius, shape.length
        side = 2 * np.pi * r * L
        ends = 2 * np.pi * r * r if isinstance(shape, Cylinder) else 4 * np.pi * r * r
        on_side = rng.random(n) < side / (side + ends)
        p, nrm = np.empty((n, 3)), np.empty((n, 3))
        k = int(on_side.sum())
        phi = rng.random(k) * 2 * np.pi
        nrm[on_side] = np.stack([np.cos(phi), np.sin(phi), np.zeros(k)], 1)
        p[on_side] = r * nrm[on_side] + np.outer(rng.uniform(-L / 2, L / 2, k), [0, 0, 1])
        m = n - k
        top = rng.random(m) < 0.5
        zc = np.where(top, L / 2, -L / 2)
        if isinstance(shape, Cylinder):  # a disc: radius sqrt(uniform) for uniform area
            rr, ph = r * np.sqrt(rng.random(m)), rng.random(m) * 2 * np.pi
            p[~on_side] = np.stack([rr * np.cos(ph), rr * np.sin(ph), zc], 1)
            nrm[~on_side] = np.stack([np.zeros(m), np.zeros(m), np.sign(zc)], 1)
        else:  # a hemisphere on each end
            d = _unit(rng.normal(size=(m, 3)))
            d[:, 2] = np.abs(d[:, 2]) * np.sign(zc)
            nrm[~on_side] = d
            p[~on_side] = r * d + np.outer(zc, [0, 0, 1])
        return p, nrm
    if isinstance(shape, Box):
        h = 0.5 * shape.size
        areas = np.array([4 * h[1] * h[2], 4 * h[0] * h[2], 4 * h[0] * h[1]])
        axis = rng.choice(3, size=n, p=areas / areas.sum())
        sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
        p = rng.uniform(-1, 1, (n, 3)) * h
        p[np.arange(n), axis] = sign * h[axis]
        nrm = np.zeros((n, 3))
        nrm[np.arange(n), axis] = sign
        return p, nrm
    if isinstance(shape, MeshShape):
        return sample_mesh(shape, n, seed=int(rng.integers(2**31)))
    raise TypeError(f"unknown shape {type(shape).__name__}")


def sample_surface(body: Body, n: int, seed: int = 0) -> SurfaceSamples:
    """``n`` area-weighted points on ``body``'s surface in S, with outward normals."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    rng = np.random.default_rng(seed)
    p, nrm = _sample_local(body.shape, int(n), rng)
    R = body.rotation
    return SurfaceSamples(p @ R.T + body.center, nrm @ R.T, _shape_area(body.shape))
