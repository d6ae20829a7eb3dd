r"""Newton-Euler model of a rigid free-flyer, its RK4 discretization and analytic Jacobians.

State ``x`` (13 numbers): position ``r`` in S [m], attitude ``q`` B -> S (scalar last),
velocity ``v`` **in S** [m/s], body rate ``w`` in B [rad/s]. Input ``u``: thruster forces [N].
Keeping ``v`` in the inertial frame makes the translational part linear in ``v`` (only the thrust
direction rotates), so the keep-out and keep-in constraints on positions stay simple.

.. math::
    \dot r = v,\quad \dot q = \tfrac12 q \otimes [\omega; 0],\quad
    \dot v = R(q) M_F u / m,\quad \dot\omega = J^{-1} (M_\tau u - \omega \times J \omega)

The discrete map ``x+ = f(x, u)`` is one RK4 step of length ``dt`` with ``u`` held (ZOH),
followed by renormalizing ``q``. Linearization uses the 12-number error state
``dx = (dr, dtheta, dv, dw)`` with ``q = qbar * Exp(dtheta)`` (body-frame small rotation): the
Jacobians ``A = d dx+ / d dx`` and ``B = d dx+ / du`` are exact derivatives of the RK4 map,
propagated through its four stages by the chain rule. No quaternion norm constraint is needed.
All functions are vectorized over a leading batch axis (the horizon).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotation import quat_conj, quat_error, quat_exp, quat_left, quat_mul, quat_normalize, quat_right, quat_to_rot, skew
from .vehicle import Vehicle

NX = 13  #: size of the full state
NDX = 12  #: size of the error state
R_, Q_, V_, W_ = slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13)
DR, DTH, DV, DW = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)

_CONJ = np.diag([-1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class RigidBodyModel:
    """The parameters the dynamics need, taken from a :class:`Vehicle`.

    Attributes:
        mass: [kg]; inertia: 3x3 in B [kg m^2]; allocation: 6 x n, ``[F_B; tau_B] = M u``.
    """

    mass: float
    inertia: np.ndarray
    allocation: np.ndarray

    @classmethod
    def from_vehicle(cls, vehicle: Vehicle) -> "RigidBodyModel":
        return cls(vehicle.mass, np.array(vehicle.inertia), np.array(vehicle.allocation))

    @property
    def n_u(self) -> int:
        return self.allocation.shape[1]

    @property
    def inertia_inv(self) -> np.ndarray:
        return np.linalg.inv(self.inertia)


_C1 = [1, 2, 0]
_C2 = [2, 0, 1]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` along the last axis (faster than np.cross for small batches)."""
    return a[..., _C1] * b[..., _C2] - a[..., _C2] * b[..., _C1]


def make_state(r, q, v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Pack a 13-vector ``[r, q, v, w]``."""
    return np.concatenate([np.asarray(r, float), np.asarray(q, float), np.asarray(v, float), np.asarray(w, float)])


class Dynamics:
    """Continuous and discrete dynamics of one vehicle model, with Jacobians.

    Precomputes the constant pieces (``M_F / m``, ``J^-1 M_tau``) once.
    """

    def __init__(self, model: RigidBodyModel, dt: float):
        if not dt > 0:
            raise ValueError(f"dt must be > 0 [s], got {dt}")
        self.model = model
        self.dt = float(dt)
        self.J = np.array(model.inertia, dtype=float)
        self.Jinv = np.linalg.inv(self.J)
        self.MF_m = np.array(model.allocation[:3], dtype=float) / model.mass  # (3, n)
        self.JinvMt = self.Jinv @ model.allocation[3:]  # (3, n)
        self.n_u = model.allocation.shape[1]

    # ---- continuous ------------------------------------------------------------------------
    def xdot(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Time derivative of the 13-state, batched over a leading axis (``x`` and ``u`` alike)."""
        q = x[..., Q_]
        w = x[..., W_]
        out = np.empty(x.shape)
        out[..., R_] = x[..., V_]
        # q * [w; 0] = L(q)[:, :3] w
        out[..., Q_] = 0.5 * np.einsum("...ij,...j->...i", quat_left(q)[..., :, :3], w)
        out[..., V_] = np.einsum("...ij,...j->...i", quat_to_rot(q), u @ self.MF_m.T)
        Jw = w @ self.J.T
        out[..., W_] = u @ self.JinvMt.T - _cross(w, Jw) @ self.Jinv.T
        return out

    def jac_continuous(self, x: np.ndarray, u: np.ndarray):
        """``(Fx, Fu)``: Jacobians of ``xdot`` w.r.t. the 13-state and the input, batched."""
        batch = x.shape[:-1]
        q = x[..., Q_]
        w = x[..., W_]
        Fx = np.zeros(batch + (NX, NX))
        Fu = np.zeros(batch + (NX, self.n_u))
        Fx[..., R_, V_] = np.eye(3)
        wq = np.concatenate([w, np.zeros(batch + (1,))], axis=-1)
        Fx[..., Q_, Q_] = 0.5 * quat_right(wq)
        Fx[..., Q_, W_] = 0.5 * quat_left(q)[..., :, :3]
        fb = u @ self.MF_m.T
        fq = np.concatenate([fb, np.zeros(batch + (1,))], axis=-1)
        # d/dq of vec(q * f * q^*) = Rm(f * q^*) + L(q * f) C
        dq = quat_right(quat_mul(fq, quat_conj(q))) + quat_left(quat_mul(q, fq)) @ _CONJ
        Fx[..., V_, Q_] = dq[..., :3, :]
        Fu[..., V_, :] = quat_to_rot(q) @ self.MF_m
        Jw = w @ self.J.T
        # d/dw of -J^-1 (w x J w) = J^-1 ([J w]x - [w]x J)
        Fx[..., W_, W_] = self.Jinv @ (skew(Jw) - skew(w) @ self.J)
        Fu[..., W_, :] = self.JinvMt
        return Fx, Fu

    # ---- discrete ---------------------------------------------------------------------------
    def step(self, x: np.ndarray, u: np.ndarray, dt: float | None = None) -> np.ndarray:
        """One RK4 step with ``u`` held, quaternion renormalized (batched)."""
        h = self.dt if dt is None else float(dt)
        k1 = self.xdot(x, u)
        k2 = self.xdot(x + 0.5 * h * k1, u)
        k3 = self.xdot(x + 0.5 * h * k2, u)
        k4 = self.xdot(x + h * k3, u)
        xn = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        xn[..., Q_] = quat_normalize(xn[..., Q_])
        return xn

    def rollout(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
        """States ``x_0 .. x_N`` from ``x0`` under inputs ``us`` of shape ``(N, n)``."""
        xs = np.empty((len(us) + 1, NX))
        xs[0] = x0
        for k, u in enumerate(us):
            xs[k + 1] = self.step(xs[k], u)
        return xs

    def linearize(self, x: np.ndarray, u: np.ndarray, dt=None):
        """Error-state Jacobians of the discrete map at ``(x, u)``, batched.

        ``dt`` [s] defaults to the model's step; an array gives each batch entry its own step
        (non-uniform MPC knots).

        Returns:
            ``(xn, A, B)``: ``xn = f(x, u)`` (13), ``A`` (12 x 12) and ``B`` (12 x n) with
            ``f(x (+) dx, u + du) (-) xn = A dx + B du + O(|dx|^2 + |du|^2)``.

        The four RK4 stage points are computed first; the continuous Jacobians at all of them are
        then evaluated in one batched call, and the stage sensitivities chained:
        ``K1 = F1``, ``K2 = F2 (I + h/2 K1)``, ``K3 = F3 (I + h/2 K2)``, ``K4 = F4 (I + h K3)``,
        ``Phi = I + h/6 (K1 + 2 K2 + 2 K3 + K4)`` (likewise for the input).
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        single = x.ndim == 1
        if single:
            x, u = x[None], u[None]
        n = len(x)
        h = np.broadcast_to(np.asarray(self.dt if dt is None else dt, dtype=float), (n,))[:, None]
        hm = h[:, :, None]
        k1 = self.xdot(x, u)
        x2 = x + 0.5 * h * k1
        k2 = self.xdot(x2, u)
        x3 = x + 0.5 * h * k2
        k3 = self.xdot(x3, u)
        x4 = x + h * k3
        k4 = self.xdot(x4, u)
        F, G = self.jac_continuous(np.concatenate([x, x2, x3, x4]), np.concatenate([u, u, u, u]))
        F1, F2, F3, F4 = F[:n], F[n:2 * n], F[2 * n:3 * n], F[3 * n:]
        # Fu is the same constant block for the w rows; only the v rows depend on the stage
        G1, G2, G3, G4 = G[:n], G[n:2 * n], G[2 * n:3 * n], G[3 * n:]
        FG = np.concatenate([F1, G1], axis=2)  # [K1 | L1]
        KL2 = np.concatenate([F2, G2], axis=2) + (0.5 * hm) * (F2 @ FG)
        KL3 = np.concatenate([F3, G3], axis=2) + (0.5 * hm) * (F3 @ KL2)
        KL4 = np.concatenate([F4, G4], axis=2) + hm * (F4 @ KL3)
        PG = (hm / 6.0) * (FG + 2.0 * KL2 + 2.0 * KL3 + KL4)
        PG[:, np.arange(NX), np.arange(NX)] += 1.0
        Phi, Gam = PG[:, :, :NX], PG[:, :, NX:]
        xn = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        qraw = xn[:, Q_]
        nq = np.sqrt(np.einsum("ni,ni->n", qraw, qraw))[:, None]
        qn = qraw / nq
        xn[:, Q_] = qn
        # input map: q = qbar * Exp(dth)  ->  dq/ddth = 1/2 L(qbar)[:, :3]
        Gin = 0.5 * quat_left(x[:, Q_])[:, :, :3]  # (n, 4, 3)
        # output map: dth+ = 2 vec(qn^* * dqn), dqn = (I - qn qn^T)/|qraw| dqraw
        Nrm = (np.eye(4) - qn[:, :, None] * qn[:, None, :]) / nq[:, :, None]
        Gout = 2.0 * quat_left(quat_conj(qn))[:, :3, :] @ Nrm  # (n, 3, 4)
        # A = Gout_full @ Phi @ Gin_full, B = Gout_full @ Gam, with Gin/Gout acting on q only
        PhiG = np.concatenate([Phi[:, :, 0:3], Phi[:, :, Q_] @ Gin, Phi[:, :, 7:13], Gam], axis=2)  # (n, 13, 12 + nu)
        AB = np.empty((n, NDX, NDX + self.n_u))
        AB[:, 0:3] = PhiG[:, 0:3]
        AB[:, 3:6] = Gout @ PhiG[:, Q_]
        AB[:, 6:12] = PhiG[:, 7:13]
        A = AB[:, :, :NDX]
        B = AB[:, :, NDX:]
        if single:
            return xn[0], A[0], B[0]
        return xn, A, B


def state_error(x: np.ndarray, xbar: np.ndarray) -> np.ndarray:
    """Error state ``x (-) xbar`` = ``(r - rbar, Log(qbar^* q), v - vbar, w - wbar)``, batched."""
    d = np.empty(np.broadcast_shapes(x.shape, xbar.shape)[:-1] + (NDX,))
    d[..., DR] = x[..., R_] - xbar[..., R_]
    d[..., DTH] = quat_error(x[..., Q_], xbar[..., Q_])
    d[..., DV] = x[..., V_] - xbar[..., V_]
    d[..., DW] = x[..., W_] - xbar[..., W_]
    return d


def state_retract(xbar: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """``xbar (+) dx``: the state whose error from ``xbar`` is ``dx``, batched."""
    x = np.empty(np.broadcast_shapes(xbar.shape[:-1], dx.shape[:-1]) + (NX,))
    x[..., R_] = xbar[..., R_] + dx[..., DR]
    x[..., Q_] = quat_mul(xbar[..., Q_], quat_exp(dx[..., DTH]))
    x[..., V_] = xbar[..., V_] + dx[..., DV]
    x[..., W_] = xbar[..., W_] + dx[..., DW]
    return x
