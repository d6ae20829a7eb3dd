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

The arrays are tiny, so the cost is the number of numpy calls: the RK4 stages are evaluated in
a structured form (see :class:`Dynamics`) in which each stage's values and sensitivities come
from a few small matmuls, and only the rotational sensitivities are chained. The same model
computed the obvious way (full 13 x 13 chain rule through the four stages) is in
qpmpc/dynamics_reference.py; the tests check the two agree to 1e-12.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotation import (
    quat_conj,
    quat_error,
    quat_exp,
    quat_left,
    quat_mul,
    quat_right,
    quat_to_rot,
    skew,
)
from .vehicle import Vehicle

NX = 13  #: size of the full state
NDX = 12  #: size of the error state
R_, Q_, V_, W_ = slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13)
DR, DTH, DV, DW = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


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
    def from_vehicle(cls, vehicle: Vehicle) -> RigidBodyModel:
        return cls(vehicle.mass, np.array(vehicle.inertia), np.array(vehicle.allocation))

    @property
    def n_u(self) -> int:
        return self.allocation.shape[1]


def make_state(r, q, v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Pack a 13-vector ``[r, q, v, w]``."""
    return np.concatenate([np.asarray(r, float), np.asarray(q, float), np.asarray(v, float), np.asarray(w, float)])


# Stage matrix Y = [y | Q] (13 slots x 13 columns). Slots (b, w, q, v), with b = J^-1 M_tau u held
# with the input (b' = 0); value column y = (b, w / 2, q / 2, 0); sensitivity columns
# Q = d slot / d(dth, dw, db, da), a = M_F u / m, where the v slots carry d a / d a = I.
_NS = 13
_SW, _SQ, _SV = slice(3, 6), slice(6, 10), slice(10, 13)
_SROT = slice(3, 10)  # the slots that change over the stages (w, q)
_SQV = slice(6, 13)
# stage features f = (b, y_w, y_q, a, 1): F = f @ CR, and y_q (x) (y_q, a) gives [D | R]
_NF = 14
_FQA = slice(6, 13)
# RK4 stage weights: row 0 for x+ = x + h/6 sum_i w_i k_i, row 1 for the position,
# r+ = r + h v + h^2/6 (kv_1 + kv_2 + kv_3)
_WT = np.array([[1.0, 2.0, 2.0, 1.0], [1.0, 1.0, 1.0, 0.0]])
# step scale of the columns of Y (y holds z / 2)
_SCOL = np.array([0.5] + [1.0] * 12)

if hasattr(np, "vecdot"):  # numpy >= 2
    _sumsq = np.vecdot
else:  # pragma: no cover
    def _sumsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.einsum("...i,...i->...", a, b)


def _step_factors(h) -> np.ndarray:
    """``(h / 6, h^2 / 6)`` shaped ``(2, n, 1, 1)`` for an ``(n, 1, 1)`` step, ``(2, 1, 1, 1)`` for a float."""
    h6 = h / 6.0
    if isinstance(h6, np.ndarray):
        hfac = np.empty((2,) + h6.shape)
        hfac[0] = h6
        np.multiply(h, h6, out=hfac[1])
        return hfac
    return np.array([h6, h * h6]).reshape(2, 1, 1, 1)


def _basis(k: int, size: int) -> np.ndarray:
    e = np.zeros(size)
    e[k] = 1.0
    return e


def _rot_bilinear() -> np.ndarray:
    """``Bq[k, m] (3 x 3)``: the symmetric bilinear form of ``quat_to_rot``, ``R(q) = sum q_k q_m Bq[k, m]``.

    Taken from ``quat_to_rot`` itself by polarization (exact: its entries are small integers), so
    it is the homogeneous quadratic form, ``|q|^2 R(q / |q|)`` for a non-unit ``q``.
    """
    E = np.eye(4)
    Rk = quat_to_rot(E)
    Bq = np.empty((4, 4, 3, 3))
    for k in range(4):
        for m in range(4):
            Bq[k, m] = Rk[k] if k == m else 0.5 * (quat_to_rot(E[k] + E[m]) - Rk[k] - Rk[m])
    return Bq


class Dynamics:
    r"""Continuous and discrete dynamics of one vehicle model, with Jacobians.

    Precomputes the constant pieces (``M_F / m``, ``J^-1 M_tau``) once, and the constant maps of
    the stage evaluation below.

    **Stage evaluation.** The input enters only through ``a = M_F u / m`` and ``b = J^-1 M_tau u``,
    both held over the step; ``b`` is carried as a state with ``b' = 0``. ``q' = 1/2 q * [w; 0]``
    and ``w' = b - J^-1 (w x J w)`` are homogeneous quadratics in ``(q, w)`` plus ``b``, so their
    Jacobian ``F = d(w', q')/d(b, w, q)`` (7 x 10) is linear in ``y = (b, w / 2, q / 2)``,
    ``F = (y, a, 1) @ CR`` for one constant map, and by Euler's theorem ``(w', q') = F y``: the
    values and the sensitivities of a stage come from one matmul ``F [y | Q]``. The translational
    part does not feed back: ``v' = R(q) a`` (``R`` the quadratic form of ``quat_to_rot``) and
    ``D(q, a) = d(R(q) a)/dq`` are bilinear, and ``[D | R]`` for all four stages comes from
    ``y_q (x) (y_q, a)`` times a constant map; with the ``v`` slots of ``Y`` holding ``(0, da)``,
    ``[D | R] [y | Q]_(q, v) = [R a | D dq + R da]``. ``r' = v`` is integrated in closed form.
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
        self._build_maps()

    def _build_maps(self) -> None:
        """Constant maps of the stage evaluation and of the error-state Jacobians (class doc)."""
        nu = self.n_u
        U_ = slice(NX, NX + nu)
        # stage-1 features f_1 = [x, u, 1] @ CF = (b, w / 2, q / 2, a, 1)
        CF = np.zeros((NX + nu + 1, _NF))
        CF[U_, 0:3] = self.JinvMt.T
        CF[W_, 3:6] = 0.5 * np.eye(3)
        CF[Q_, 6:10] = 0.5 * np.eye(4)
        CF[U_, 10:13] = self.MF_m.T
        CF[-1, 13] = 1.0
        self._CF = CF
        # Y_1 = f_1 @ CY: [y_1 | I for db and dw, dq/ddth = 1/2 L(q)[:, :3] = L(y_q)[:, :3], I for da]
        CY = np.zeros((_NF, _NS, _NS))
        CY[0:10, 0:10, 0] = np.eye(10)
        CY[13, 0:3, 7:10] = np.eye(3)
        CY[13, _SW, 4:7] = np.eye(3)
        for k in range(4):
            CY[6 + k, _SQ, 1:4] = quat_left(_basis(k, 4))[:, :3]
        CY[13, _SV, 10:13] = np.eye(3)
        self._CY = CY.reshape(_NF, -1)
        # F = f @ CR (7 x 10: rows w', q'; cols b, w, q); w = 2 y_w, q = 2 y_q
        CR = np.zeros((_NF, 7, 10))
        CR[13, 0:3, 0:3] = np.eye(3)  # dw'/db
        for j in range(3):
            e = _basis(j, 3)
            CR[3 + j, 0:3, 3:6] = 2.0 * self.Jinv @ (skew(self.J @ e) - skew(e) @ self.J)  # J^-1 ([Jw]x - [w]x J)
            CR[3 + j, 3:7, 6:10] = quat_right(_basis(j, 4))  # 1/2 Rm([w; 0])
        for k in range(4):
            CR[6 + k, 3:7, 3:6] = quat_left(_basis(k, 4))[:, :3]  # 1/2 L(q)[:, :3]
        self._CR = CR.reshape(_NF, -1)
        # [D | R] (3 x 7 on the q and v slots) from g = y_q (x) (y_q, a):
        # D[j, m] = 2 sum_k q_k Bq[k, m, j, l] a_l, R[j, l] = sum_km q_k q_m Bq[k, m, j, l]
        Bq = _rot_bilinear()  # (k, m, j, l)
        CD = np.zeros((4, 7, 3, 7))
        CD[:, 0:4, :, 4:7] = 4.0 * Bq  # [k, m, j, l]
        CD[:, 4:7, :, 0:4] = 4.0 * Bq.transpose(0, 3, 2, 1)  # [k, l, j, m]
        self._CD = CD.reshape(28, -1)
        # output map: vec(qn^* * p) / |qraw| = sum_k (qraw_k / |qraw|^2) TG[k] p (3 x 4), times 2
        self._TG = 2.0 * np.stack([quat_left(quat_conj(_basis(k, 4)))[:3, :] for k in range(4)]).reshape(4, 12)
        # (dth, dw, db, da) columns -> (A, B) columns; constant part of A (dr+/dr = dv+/dv = I)
        P = np.zeros((12, NDX + nu))
        P[0:3, DTH] = np.eye(3)
        P[3:6, DW] = np.eye(3)
        P[6:9, NDX:] = self.JinvMt
        P[9:12, NDX:] = self.MF_m
        self._P = P
        E = np.zeros((NDX, NDX + nu))
        E[DR, DR] = np.eye(3)
        E[DV, DV] = np.eye(3)
        self._E = E
        self._I3 = np.eye(3)

    def _input_rows(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``[x, u, 1]`` of shape ``(n, 13 + n_u + 1)``."""
        xu = np.empty((len(x), NX + self.n_u + 1))
        xu[:, :NX] = x
        xu[:, NX:-1] = u
        xu[:, -1] = 1.0
        return xu

    def _translational(self, f: np.ndarray) -> np.ndarray:
        """``[D | R]`` (``(..., 3, 7)``, on the q and v slots) of the stage features ``f`` (``(..., 14)``)."""
        g = f[..., _SQ, None] * f[..., None, _FQA]  # y_q (x) (y_q, a)
        return (g.reshape(-1, 28) @ self._CD).reshape(f.shape[:-1] + (3, 7))

    def _as_batch(self, x, u):
        """``(x (n, 13), u (n, n_u), leading shape)``; an input without the state's leading axes is
        shared by every state."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        lead = x.shape[:-1]
        if u.shape[:-1] != lead:
            u = np.broadcast_to(u, lead + u.shape[-1:])
        x2 = x.reshape(-1, NX)
        return x2, u.reshape(len(x2), self.n_u), lead

    # ---- continuous ------------------------------------------------------------------------
    def xdot(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Time derivative of the 13-state, batched over a leading axis (``x`` and ``u`` alike)."""
        x2, u2, lead = self._as_batch(x, u)
        n = len(x2)
        f = self._input_rows(x2, u2) @ self._CF
        k = np.empty((n, 10, 1))  # (w', q', v')
        np.matmul((f @ self._CR).reshape(n, 7, 10), f[:, 0:10, None], out=k[:, 0:7])
        np.matmul(self._translational(f)[:, :, 0:4], f[:, _SQ, None], out=k[:, 7:10])  # R a = D y_q
        out = np.empty((n, NX))
        out[:, R_] = x2[:, V_]
        out[:, 3:10] = k[:, 3:10, 0]  # q', v'
        out[:, W_] = k[:, 0:3, 0]
        return out.reshape(lead + (NX,))

    # ---- discrete ---------------------------------------------------------------------------
    def _rk4(self, x: np.ndarray, u: np.ndarray, h, h3, hfac):
        """One RK4 step of the ``(n, 13)`` states, with the stage sensitivities (class doc).

        ``h`` is a float or an ``(n, 1)`` array, ``h3`` the same as a float or ``(n, 1, 1)`` and
        ``hfac = _step_factors(h3)``. The stage matrices are
        stepped like the state: ``Y_2 = Y_1 + h/2 K_1``, ``Y_3 = Y_1 + h/2 K_2``,
        ``Y_4 = Y_1 + h K_3`` with ``K_i = F_i Y_i`` (halved on the value column, which holds
        ``z / 2``), the ``v`` rows of ``K_i`` being ``[D_i | R_i] Y_i``.
        Returns ``(xn, Y1, Sh, qs)``: the step (quaternion renormalized), ``Y_1``, the scaled stage
        sums ``Sh = (h/6 sum_i w_i K_i, h^2/6 sum_{i<4} K_i)`` (``(2, n, 13, 13)``) and
        ``qraw / |qraw|^2`` (``(n, 4)``, for the output map).
        """
        n = len(x)
        f = np.empty((4, n, _NF))  # stage features
        np.matmul(self._input_rows(x, u), self._CF, out=f[0])
        f[1:] = f[0]
        Ys = np.empty((4, n, _NS, _NS))
        np.matmul(f[0], self._CY, out=Ys[0].reshape(n, _NS * _NS))
        Y1 = Ys[0]
        Ks = np.zeros((4, n, _NS, _NS))  # b rows stay 0, v rows are filled after the loop
        hs = (0.5 * h3) * _SCOL
        hc = (hs, hs, h3 * _SCOL)
        for i in range(4):
            np.matmul((f[i] @ self._CR).reshape(n, 7, 10), Ys[i, :, 0:10], out=Ks[i, :, _SROT])
            if i < 3:
                np.add(Y1, hc[i] * Ks[i], out=Ys[i + 1])
                f[i + 1, :, _SROT] = Ys[i + 1, :, _SROT, 0]
        np.matmul(self._translational(f), Ys[:, :, _SQV], out=Ks[:, :, _SV])
        Sh = (_WT @ Ks.reshape(4, -1)).reshape(2, n, _NS, _NS)
        Sh *= hfac
        xn = np.empty((n, NX))
        np.add(x[:, 3:10], Sh[0, :, _SQV, 0], out=xn[:, 3:10])  # q, v
        np.add(x[:, W_], Sh[0, :, _SW, 0], out=xn[:, W_])
        np.add(x[:, R_], Sh[1, :, _SV, 0], out=xn[:, R_])
        xn[:, R_] += h * x[:, V_]
        qraw = xn[:, Q_]
        nq2 = _sumsq(qraw, qraw)[:, None]
        qs = qraw / nq2
        qraw /= np.sqrt(nq2)
        return xn, Y1, Sh, qs

    def step(self, x: np.ndarray, u: np.ndarray, dt: float | None = None) -> np.ndarray:
        """One RK4 step with ``u`` held, quaternion renormalized (batched).

        The same computation as the ``xn`` of :meth:`linearize` (so the two agree to the bit).
        """
        h = self.dt if dt is None else float(dt)
        x2, u2, lead = self._as_batch(x, u)
        return self._rk4(x2, u2, h, h, _step_factors(h))[0].reshape(lead + (NX,))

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

        The derivatives are those of the RK4 map (``xn`` is bit-identical to :meth:`step`), with
        its structure exploited: ``(q, w)`` does not depend on ``(r, v)`` and ``u`` enters only
        through ``(a, b)``, so the stage sensitivities need only the columns ``(dth, dw, db, da)``,
        starting from ``dq_1/ddth = 1/2 L(qbar)[:, :3]``, and are stepped with the stage values
        (see ``_rk4``). Then ``d(q, w, v)+ = (Q_1, dv) + h/6 sum w_i K_i``,
        ``dr+ = dr + h dv + h^2/6 (dkv_1 + dkv_2 + dkv_3)``,
        ``dth+ = 2/|qraw| L(qn^*)[:3] dqraw`` (the normalization's projector drops out, as
        ``L(qn^*)[:3] qn = 0``), and ``d/du = d/db J^-1 M_tau + d/da M_F / m``.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        single = x.ndim == 1
        if single:
            x, u = x[None], u[None]
        n = len(x)
        h = self.dt if dt is None else np.asarray(dt, dtype=float)
        if np.ndim(h) == 0:
            h = h3 = float(h)
        else:
            h = (h if h.shape == (n,) else np.broadcast_to(h, (n,))).reshape(n, 1)
            h3 = h.reshape(n, 1, 1)
        hfac = _step_factors(h3)
        xn, Y1, Sh, qs = self._rk4(x, u, h, h3, hfac)
        # rows (r, th, v, w) x cols (dth, dw, db, da), then mapped to the (A, B) columns
        Yf = Y1[:, _SROT, 1:] + Sh[0, :, _SROT, 1:]  # d(w, qraw)+
        M = np.empty((n, NDX, 12))
        M[:, DR] = Sh[1, :, _SV, 1:]
        np.matmul((qs @ self._TG).reshape(n, 3, 4), Yf[:, 3:7], out=M[:, DTH])
        M[:, DV] = Sh[0, :, _SV, 1:]
        M[:, DW] = Yf[:, 0:3]
        AB = (M.reshape(n * NDX, 12) @ self._P).reshape(n, NDX, NDX + self.n_u)
        AB += self._E
        AB[:, DR, DV] = h3 * self._I3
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
