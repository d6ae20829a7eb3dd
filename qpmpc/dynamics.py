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
        """Time derivative of the 13-state, batched over leading axes."""
        q = x[..., Q_]
        v = x[..., V_]
        w = x[..., W_]
        out = np.empty(np.broadcast_shapes(x.shape, x.shape))
        out[..., R_] = v
        wq = np.concatenate([w, np.zeros(w.shape[:-1] + (1,))], axis=-1)
        out[..., Q_] = 0.5 * quat_mul(q, wq)
        fb = u @ self.MF_m.T  # body force / m
        out[..., V_] = np.einsum("...ij,...j->...i", quat_to_rot(q), fb)
        Jw = w @ self.J.T
        out[..., W_] = (u @ self.JinvMt.T) - np.cross(w, Jw) @ self.Jinv.T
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

    def linearize(self, x: np.ndarray, u: np.ndarray):
        """Error-state Jacobians of the discrete map at ``(x, u)``, batched.

        Returns:
            ``(xn, A, B)``: ``xn = f(x, u)`` (13), ``A`` (12 x 12) and ``B`` (12 x n) with
            ``f(x (+) dx, u + du) (-) xn = A dx + B du + O(|dx|^2 + |du|^2)``.
        """
        h = self.dt
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        batch = x.shape[:-1]
        I = np.eye(NX)
        k1 = self.xdot(x, u)
        F1, G1 = self.jac_continuous(x, u)
        x2 = x + 0.5 * h * k1
        k2 = self.xdot(x2, u)
        F2, G2 = self.jac_continuous(x2, u)
        x3 = x + 0.5 * h * k2
        k3 = self.xdot(x3, u)
        F3, G3 = self.jac_continuous(x3, u)
        x4 = x + h * k3
        k4 = self.xdot(x4, u)
        F4, G4 = self.jac_continuous(x4, u)
        # stage sensitivities dk_i/dx (K) and dk_i/du (L)
        K1, L1 = F1, G1
        K2 = F2 + 0.5 * h * F2 @ K1
        L2 = G2 + 0.5 * h * F2 @ L1
        K3 = F3 + 0.5 * h * F3 @ K2
        L3 = G3 + 0.5 * h * F3 @ L2
        K4 = F4 + h * F4 @ K3
        L4 = G4 + h * F4 @ L3
        Phi = I + (h / 6.0) * (K1 + 2 * K2 + 2 * K3 + K4)
        Gam = (h / 6.0) * (L1 + 2 * L2 + 2 * L3 + L4)
        xn = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        qraw = xn[..., Q_]
        nq = np.linalg.norm(qraw, axis=-1, keepdims=True)
        qn = qraw / nq[..., None] if False else qraw / nq
        xn[..., Q_] = qn
        # input map: q = qbar * Exp(dth)  ->  dq/ddth = 1/2 L(qbar)[:, :3]
        Gin = 0.5 * quat_left(x[..., Q_])[..., :, :3]  # (..., 4, 3)
        # output map: dth+ = 2 vec(qn^* * dqn), dqn = (I - qn qn^T)/|qraw| dqraw
        Nrm = (np.eye(4) - qn[..., :, None] * qn[..., None, :]) / nq[..., None]
        Gout = 2.0 * quat_left(quat_conj(qn))[..., :3, :] @ Nrm  # (..., 3, 4)
        A = np.empty(batch + (NDX, NDX))
        B = np.empty(batch + (NDX, self.n_u))
        # rows of Phi for (r, v, w) and the quaternion, columns through Gin
        rows_lin = np.r_[0:3, 7:13]
        cols_lin = np.r_[0:3, 7:13]
        drow = np.r_[0:3, 6:12]
        # A = Gout_full @ Phi @ Gin_full
        PhiGin_q = Phi[..., :, Q_] @ Gin  # (..., 13, 3)
        A[..., drow[:, None], drow[None, :]] = Phi[..., rows_lin[:, None], cols_lin[None, :]]
        A[..., drow, DTH] = PhiGin_q[..., rows_lin, :]
        A[..., DTH, drow] = Gout @ Phi[..., Q_, :][..., :, cols_lin]
        A[..., DTH, DTH] = Gout @ PhiGin_q[..., Q_, :]
        B[..., drow, :] = Gam[..., rows_lin, :]
        B[..., DTH, :] = Gout @ Gam[..., Q_, :]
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
