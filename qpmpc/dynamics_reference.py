r"""Plain reference implementation of the model in qpmpc/dynamics.py (for review and tests).

:class:`~qpmpc.dynamics.Dynamics` evaluates the RK4 step and its Jacobians in a structured form
that is fast but hard to read. This module computes the same things the obvious way, with the
same equations (docs/architecture.md, "The model"):

* :func:`xdot`: ``r' = v``, ``q' = 1/2 q * [w; 0]``, ``v' = R(q) M_F u / m``,
  ``w' = J^-1 (M_tau u - w x J w)``;
* :func:`jacobians_continuous`: ``F = dxdot/dx`` (13 x 13, the quaternion as 4 numbers) and
  ``G = dxdot/du`` (13 x n);
* :func:`linearize`: one RK4 step ``x+ = x + h/6 (k1 + 2 k2 + 2 k3 + k4)`` with ``u`` held, the
  quaternion renormalized, and its error-state Jacobians by the straight chain rule through the
  four stages (``dk_i = F_i dx_i + G_i du`` with ``dx_2 = dx + h/2 dk_1`` ...), mapped to the
  error state ``(dr, dtheta, dv, dw)`` by ``dq = 1/2 L(q)[:, :3] dtheta`` on the way in and
  ``dtheta+ = 2 L(qn^*)[:3] N dqraw`` (``N`` the normalization's Jacobian) on the way out.

It allocates full 13 x 13 matrices at every stage, which is why the controller does not use
it. tests/test_dynamics.py checks that the two agree to 1e-12 or better (4e-16 measured) over random batches,
steps and rates, and that both agree with central finite differences.
"""

from __future__ import annotations

import numpy as np

from .dynamics import NDX, Dynamics
from .rotation import quat_conj, quat_left, quat_mul, quat_right, quat_to_rot, skew

_CONJ4 = np.diag([-1.0, -1.0, -1.0, 1.0])


def xdot(dyn: Dynamics, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Time derivative of the 13-state (batched over leading axes of ``x`` and ``u`` alike)."""
    q, w = x[..., 3:7], x[..., 10:13]
    out = np.empty(x.shape)
    out[..., 0:3] = x[..., 7:10]
    out[..., 3:7] = 0.5 * np.einsum("...ij,...j->...i", quat_left(q)[..., :, :3], w)
    out[..., 7:10] = np.einsum("...ij,...j->...i", quat_to_rot(q), u @ dyn.MF_m.T)
    out[..., 10:13] = u @ dyn.JinvMt.T - np.cross(w, w @ dyn.J.T) @ dyn.Jinv.T
    return out


def jacobians_continuous(dyn: Dynamics, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(F, G)``: ``dxdot/dx`` (13 x 13) and ``dxdot/du`` (13 x n), batched."""
    batch = x.shape[:-1]
    q, w = x[..., 3:7], x[..., 10:13]
    Fx = np.zeros(batch + (13, 13))
    Fu = np.zeros(batch + (13, dyn.n_u))
    Fx[..., 0:3, 7:10] = np.eye(3)  # r' = v
    # q' = 1/2 q * [w; 0] = 1/2 R([w; 0]) q = 1/2 L(q)[:, :3] w
    Fx[..., 3:7, 3:7] = 0.5 * quat_right(np.concatenate([w, np.zeros(batch + (1,))], axis=-1))
    Fx[..., 3:7, 10:13] = 0.5 * quat_left(q)[..., :, :3]
    # v' = vec(q * [f; 0] * q^*) with f = M_F u / m: the derivative of the sandwich product in q
    fq = np.concatenate([u @ dyn.MF_m.T, np.zeros(batch + (1,))], axis=-1)
    dq = quat_right(quat_mul(fq, quat_conj(q))) + quat_left(quat_mul(q, fq)) @ _CONJ4
    Fx[..., 7:10, 3:7] = dq[..., :3, :]
    Fu[..., 7:10, :] = quat_to_rot(q) @ dyn.MF_m
    # w' = J^-1 (M_tau u - w x J w): d(w x J w)/dw = [w]x J - [J w]x
    Fx[..., 10:13, 10:13] = dyn.Jinv @ (skew(w @ dyn.J.T) - skew(w) @ dyn.J)
    Fu[..., 10:13, :] = dyn.JinvMt
    return Fx, Fu


def linearize(dyn: Dynamics, x: np.ndarray, u: np.ndarray, dt=None):
    """``(xn, A, B)`` of one RK4 step, as :meth:`qpmpc.dynamics.Dynamics.linearize` returns them.

    ``dt`` defaults to the model's step; an array gives each batch entry its own step.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    single = x.ndim == 1
    if single:
        x, u = x[None], u[None]
    n = len(x)
    h = np.broadcast_to(np.asarray(dyn.dt if dt is None else dt, dtype=float), (n,))[:, None]
    hm = h[:, :, None]
    # the four stages
    k1 = xdot(dyn, x, u)
    x2 = x + 0.5 * h * k1
    k2 = xdot(dyn, x2, u)
    x3 = x + 0.5 * h * k2
    k3 = xdot(dyn, x3, u)
    x4 = x + h * k3
    k4 = xdot(dyn, x4, u)
    # their sensitivities to (x, u) by the chain rule: K_i = d k_i / d(x, u), 13 x (13 + n)
    F, G = jacobians_continuous(dyn, np.concatenate([x, x2, x3, x4]), np.concatenate([u, u, u, u]))
    FG = [np.concatenate([F[i * n:(i + 1) * n], G[i * n:(i + 1) * n]], axis=2) for i in range(4)]
    K2 = FG[1] + (0.5 * hm) * (F[n:2 * n] @ FG[0])
    K3 = FG[2] + (0.5 * hm) * (F[2 * n:3 * n] @ K2)
    K4 = FG[3] + hm * (F[3 * n:] @ K3)
    PG = (hm / 6.0) * (FG[0] + 2.0 * K2 + 2.0 * K3 + K4)
    PG[:, np.arange(13), np.arange(13)] += 1.0
    Phi, Gam = PG[:, :, :13], PG[:, :, 13:]  # d x+raw / dx, d x+raw / du
    xn = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    qraw = xn[:, 3:7]
    nq = np.sqrt(np.einsum("ni,ni->n", qraw, qraw))[:, None]
    qn = qraw / nq
    xn[:, 3:7] = qn
    # error state in: dq = 1/2 L(qbar)[:, :3] dtheta; out: dtheta+ = 2 L(qn^*)[:3] d(qraw / |qraw|)
    Gin = 0.5 * quat_left(x[:, 3:7])[:, :, :3]
    Nrm = (np.eye(4) - qn[:, :, None] * qn[:, None, :]) / nq[:, :, None]
    Gout = 2.0 * quat_left(quat_conj(qn))[:, :3, :] @ Nrm
    PhiG = np.concatenate([Phi[:, :, 0:3], Phi[:, :, 3:7] @ Gin, Phi[:, :, 7:13], Gam], axis=2)
    AB = np.empty((n, NDX, NDX + dyn.n_u))
    AB[:, 0:3] = PhiG[:, 0:3]
    AB[:, 3:6] = Gout @ PhiG[:, 3:7]
    AB[:, 6:12] = PhiG[:, 7:13]
    A, B = AB[:, :, :NDX], AB[:, :, NDX:]
    if single:
        return xn[0], A[0], B[0]
    return xn, A, B
