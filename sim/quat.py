"""The one place where quaternions cross between the project and MuJoCo.

The project (and every outside interface, see CONTRACT.md) writes unit quaternions scalar-last,
``[qx, qy, qz, qw]``, rotating body vectors into the station frame S. MuJoCo stores them
scalar-first, ``[w, x, y, z]`` (``qpos`` of a free joint, ``geom_quat``, ``body_quat``, the
``quat`` attribute in MJCF), with the same Hamilton product and the same meaning: the
quaternion of a free body rotates body-frame vectors into the world frame. So the conversion is a
pure reordering of components; no conjugation, no sign flip.

Nothing else in ``sim/`` reorders quaternion components by hand: every MuJoCo quaternion goes
through :func:`to_mujoco` or :func:`from_mujoco` (checked in ``tests/test_quat_convention.py``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["to_mujoco", "from_mujoco"]


def to_mujoco(q_xyzw) -> np.ndarray:
    """Scalar-last ``[qx, qy, qz, qw]`` -> MuJoCo scalar-first ``[w, x, y, z]`` (batched over leading axes)."""
    q = np.asarray(q_xyzw, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"a quaternion needs 4 components (last axis), got shape {q.shape}")
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def from_mujoco(q_wxyz) -> np.ndarray:
    """MuJoCo scalar-first ``[w, x, y, z]`` -> scalar-last ``[qx, qy, qz, qw]`` (batched over leading axes)."""
    q = np.asarray(q_wxyz, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"a quaternion needs 4 components (last axis), got shape {q.shape}")
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)
