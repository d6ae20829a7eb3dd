"""Unit quaternions, scalar-last ``[qx, qy, qz, qw]`` (Hamilton convention).

A quaternion ``q`` rotates body vectors into the station frame: ``v_S = R(q) v_B``. The
composition ``q_a * q_b`` means "first ``q_b`` then ``q_a``" when acting on vectors, as for
rotation matrices. Small rotations are expressed in the body frame: ``q = qbar * Exp(dtheta)``.

Every function accepts a single quaternion of shape ``(4,)`` or a stack of shape ``(..., 4)``.
"""

from __future__ import annotations

import numpy as np

_CONJ = np.array([-1.0, -1.0, -1.0, 1.0])


# L(q) and Rm(q) as index/sign tables: L(q)[i, j] = sign[i, j] * q[idx[i, j]]
_L_IDX = np.array([[3, 2, 1, 0], [2, 3, 0, 1], [1, 0, 3, 2], [0, 1, 2, 3]])
_L_SGN = np.array([[1.0, -1.0, 1.0, 1.0], [1.0, 1.0, -1.0, 1.0], [-1.0, 1.0, 1.0, 1.0], [-1.0, -1.0, -1.0, 1.0]])
_R_IDX = _L_IDX
_R_SGN = np.array([[1.0, 1.0, -1.0, 1.0], [-1.0, 1.0, 1.0, 1.0], [1.0, -1.0, 1.0, 1.0], [-1.0, -1.0, -1.0, 1.0]])
# skew(v) from the padded vector [vx, vy, vz, 0]
_S_IDX = np.array([[3, 2, 1], [2, 3, 0], [1, 0, 3]])
_S_SGN = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p * q`` of scalar-last quaternions (broadcasts over leading axes)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    return np.einsum("...ij,...j->...i", p[..., _L_IDX] * _L_SGN, q)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    return np.asarray(q, dtype=float) * _CONJ


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """``q / |q|`` along the last axis."""
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_left(q: np.ndarray) -> np.ndarray:
    """Matrix ``L(q)`` with ``q * p = L(q) @ p`` (shape ``(..., 4, 4)``)."""
    return np.asarray(q, dtype=float)[..., _L_IDX] * _L_SGN


def quat_right(q: np.ndarray) -> np.ndarray:
    """Matrix ``Rm(q)`` with ``p * q = Rm(q) @ p`` (shape ``(..., 4, 4)``)."""
    return np.asarray(q, dtype=float)[..., _R_IDX] * _R_SGN


def _rot_map() -> np.ndarray:
    """Constant 16 x 9 map from the flattened outer product ``q q^T`` to the flattened ``R(q)``."""
    x, y, z, w = 0, 1, 2, 3
    terms = {
        0: [(w, w, 1), (x, x, 1), (y, y, -1), (z, z, -1)], 1: [(x, y, 2), (w, z, -2)], 2: [(x, z, 2), (w, y, 2)],
        3: [(x, y, 2), (w, z, 2)], 4: [(w, w, 1), (x, x, -1), (y, y, 1), (z, z, -1)], 5: [(y, z, 2), (w, x, -2)],
        6: [(x, z, 2), (w, y, -2)], 7: [(y, z, 2), (w, x, 2)], 8: [(w, w, 1), (x, x, -1), (y, y, -1), (z, z, 1)],
    }
    M = np.zeros((16, 9))
    for k, ts in terms.items():
        for a, b, c in ts:
            M[4 * a + b, k] += c
    return M


_ROT_MAP = _rot_map()


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix ``R(q)`` (B -> S) of a unit quaternion, shape ``(..., 3, 3)``.

    Uses the homogeneous quadratic form (each entry a quadratic in ``q``, computed as one
    outer product times a constant map), so for a non-unit ``q`` it returns ``|q|^2`` times the
    rotation of ``q / |q|``; the dynamics rely on that (it keeps the model polynomial).
    """
    q = np.asarray(q, dtype=float)
    lead = q.shape[:-1]
    qq = (q[..., :, None] * q[..., None, :]).reshape(lead + (16,))
    return (qq @ _ROT_MAP).reshape(lead + (3, 3))


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (scalar last, ``qw >= 0``) of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    d = np.array([R[0, 0], R[1, 1], R[2, 2], tr])
    i = int(np.argmax(d))
    if i == 3:
        w = 0.5 * np.sqrt(1.0 + tr)
        q = np.array([(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w])
    else:
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 0.5 * np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 0.0))
        q = np.zeros(4)
        q[i] = s
        q[j] = (R[j, i] + R[i, j]) / (4 * s)
        q[k] = (R[k, i] + R[i, k]) / (4 * s)
        q[3] = (R[k, j] - R[j, k]) / (4 * s)
    if q[3] < 0:
        q = -q
    return q / np.linalg.norm(q)


def quat_exp(theta: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``theta`` [rad] (axis times angle)."""
    theta = np.asarray(theta, dtype=float)
    ang = np.hypot(np.hypot(theta[..., 0], theta[..., 1]), theta[..., 2])  # no underflow of squares
    # sin(a/2)/a, exact down to the smallest angles (sin(a/2) = a/2 in floating point there);
    # the floor only avoids 0/0 at a = 0, where theta is zero anyway
    k = np.sin(0.5 * ang) / np.maximum(ang, 1e-300)
    out = np.empty(theta.shape[:-1] + (4,))
    np.multiply(k[..., None], theta, out=out[..., :3])
    out[..., 3] = np.cos(0.5 * ang)
    return out


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] of a unit quaternion, the shortest one (angle in ``[0, pi]``)."""
    q = np.asarray(q, dtype=float)
    w = q[..., 3]
    # q and -q are the same rotation: take qw >= 0 (w + 0.0 turns -0.0 into +0.0)
    sgn = np.copysign(1.0, w + 0.0)
    v = q[..., :3]
    s = np.hypot(np.hypot(v[..., 0], v[..., 1]), v[..., 2])  # no underflow of squares
    # angle / |v| with angle = 2 atan2(|v|, |qw|): exact as |v| -> 0 (atan2(s, w) = s / w
    # there), the floor only avoids 0/0 at v = 0
    k = 2.0 * np.arctan2(s, np.abs(w)) / np.maximum(s, 1e-300)
    return (k * sgn)[..., None] * v


def quat_error(q: np.ndarray, qbar: np.ndarray) -> np.ndarray:
    """Body-frame rotation vector ``dtheta`` with ``q = qbar * Exp(dtheta)``."""
    return quat_log(quat_mul(quat_conj(qbar), q))


def slerp(q0: np.ndarray, q1: np.ndarray, tau: float) -> np.ndarray:
    """Spherical interpolation from ``q0`` (``tau = 0``) to ``q1`` (``tau = 1``), shortest arc."""
    return quat_mul(q0, quat_exp(tau * quat_error(q1, q0)))


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` with ``[v]x @ a = v x a`` (shape ``(..., 3, 3)``)."""
    v = np.asarray(v, dtype=float)
    pad = np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)
    return pad[..., _S_IDX] * _S_SGN
