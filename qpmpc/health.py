r"""The controller's thruster health estimate (the controller is never *told* of a fault).

Each step the measured state is compared with the model's one-step prediction from the previous
measured state and the command that was sent, and :class:`qpmpc.identify.FaultIdentifier` picks
the most parsimonious explanation of the last few seconds of residuals among: each thruster
healthy, stuck off, stuck on, or with a thrust scale, plus a mass and an inertia factor (see that
module for the fit, the penalized score, the persistence rule and excitation).

What :meth:`ThrusterHealthEstimator.update` returns to the controller is the mask of thrusters
the identification currently holds **stuck off**: the MPC plans without them. It is the
identification's judgement, not a latch: a thruster held off stays off while the residuals say
nothing about it (the plan no longer commands it, so it is carried over, see
:meth:`~qpmpc.identify.FaultIdentifier.update`), and comes back only when residuals with enough
information on it (it was commanded: an excitation pulse while held, a recovery) explain it as
healthy. (The mask latched every thruster ever identified off until :meth:`reset` before, so a
transient wrong identification took a healthy thruster away for the rest of the flight.) A thruster
identified stuck **on** is *not* in that mask: it still produces thrust, a known wrench the MPC
could use (planning with it is issue 12 item 2); masking it would also not stop it. Declaring the
*canceller* of a stuck-on thruster failed (what the previous effectiveness estimate did: the
stuck-on wrench was spread onto the opposite thruster as a negative effectiveness) disables the
very thruster needed to cancel it; the stuck-on hypothesis explains such a residual with no
parameter at any command and is chosen instead. Scaled thrusters are reported, not masked.

The estimate (:meth:`ThrusterHealthEstimator.estimate`, :meth:`fault_estimate`) and the thrusters
whose state cannot be judged because they were not commanded (:meth:`needs_excitation`) are
exposed for step records, ``summary.json`` and a recovery supervisor.
"""

from __future__ import annotations

import math

import numpy as np

from .dynamics import Dynamics
from .identify import ACCEL_FLOOR, ANG_ACCEL_FLOOR, Estimate, FaultIdentifier


def cancelled_pulse(allocation, usable, j: int, force: float, cancel_max) -> np.ndarray | None:
    """``(n,)`` an excitation pulse: thruster ``j`` at ``force`` [N] plus the least thrust of the
    ``usable`` others (at most ``cancel_max`` each, ``(n,)``) that cancels its wrench exactly (an
    LP), so a healthy vehicle feels no net force or torque and a dead ``j`` leaves the others'
    wrench in the residual; None when nothing cancels it. The controller's probes
    (``MPCSettings.probe_after_fault``) and the recovery supervisor's pulses at rest use it."""
    from scipy.optimize import linprog

    M = np.asarray(allocation, dtype=float)
    n = M.shape[1]
    cols = np.flatnonzero(np.asarray(usable, dtype=bool) & (np.arange(n) != j))
    if len(cols) == 0:
        return None
    cap = np.asarray(cancel_max, dtype=float)
    res = linprog(np.ones(len(cols)), A_eq=M[:, cols], b_eq=-M[:, j] * float(force),
                  bounds=[(0.0, float(c)) for c in cap[cols]], method="highs")
    if res.status != 0:
        return None
    p = np.zeros(n)
    p[j] = float(force)
    p[cols] = np.maximum(res.x, 0.0)
    return p


def nav_noise_sigmas(nav_noise) -> np.ndarray:
    """The stated navigation noise ``(4,)``: white-noise sigmas of position [m], velocity [m/s],
    attitude [rad] and rate [rad/s]; zeros for ``None`` or an empty sequence. The controller and
    the runtime monitor both read it so.

    Raises :class:`~qpmpc.errors.InvalidArgumentError` (a ``ValueError``) unless 4 finite sigmas >= 0.
    """
    from .errors import InvalidArgumentError

    expected = "expected 4 finite sigmas >= 0 (position m, velocity m/s, attitude rad, rate rad/s)"
    if nav_noise is None:
        return np.zeros(4)
    try:
        a = np.asarray(nav_noise, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InvalidArgumentError("nav_noise", f"{expected}, got {nav_noise!r}") from None
    if a.size == 0:
        return np.zeros(4)
    if a.shape != (4,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise InvalidArgumentError("nav_noise", f"{expected}, got {np.asarray(nav_noise).tolist()}")
    return a


def nav_noise_floors(nav_noise, dt: float) -> dict:
    """The identification's residual floors for a navigation with white-noise sigmas ``nav_noise``
    (:func:`nav_noise_sigmas`; None: no stated noise, the defaults).

    A one-step velocity residual differences two noisy measurements, so white velocity noise of
    sigma ``s_v`` puts ``sqrt(2) s_v / dt`` of acceleration noise into it (the rate likewise); the
    floor is that added in quadrature to the model floor. Without it, 2 mm / 0.5 mm/s navigation
    noise (7 mm/s^2 in the residual against a 2 mm/s^2 floor) made the identifier name healthy
    thrusters off, and the MPC planned without 7 of 12 (tests/test_identify_noise.py).
    """
    if nav_noise is None:
        return {}
    a = nav_noise_sigmas(nav_noise)
    return {"accel_floor": float(math.hypot(ACCEL_FLOOR, math.sqrt(2.0) * a[1] / dt)),
            "ang_accel_floor": float(math.hypot(ANG_ACCEL_FLOOR, math.sqrt(2.0) * a[3] / dt))}


class ThrusterHealthEstimator:
    """Thruster health from one-step residuals, for the MPC.

    Args:
        dynamics: the controller's model (its ``step`` gives the prediction when none is passed).
        dt: control period [s].
        **identify: passed on to :class:`~qpmpc.identify.FaultIdentifier` (window, noise floors,
            ``confirm``, ``min_info``, ...).
    """

    def __init__(self, dynamics: Dynamics, dt: float, **identify):
        self.dyn = dynamics
        self.dt = float(dt)
        m = dynamics.model
        self.n = dynamics.n_u
        self.identifier = FaultIdentifier(m.allocation, m.mass, m.inertia, self.dt, **identify)
        self.failed = np.zeros(self.n, dtype=bool)

    def reset(self) -> None:
        self.identifier.reset()
        self.failed[:] = False

    def set_dynamics(self, dynamics: Dynamics) -> None:
        """The model from now on (the same vehicle, its mass changed by the propellant burned):
        its predictions and its mass in the identification's signatures."""
        self.dyn = dynamics
        self.identifier.set_mass(dynamics.model.mass)

    def update(self, x_prev: np.ndarray, u_prev: np.ndarray, x_now: np.ndarray, pred: np.ndarray | None = None,
               dt: float | None = None) -> np.ndarray:
        """Fold in one step; returns the mask of thrusters held stuck off (the current
        judgement, see the module; a fresh array each call).

        ``pred`` is the nominal model's prediction ``f(x_prev, u_prev)`` over the step when the
        caller has it already (the MPC computes it in its batched linearization); ``dt`` the
        step's span [s] (default the control period).
        """
        if not math.isfinite(float(np.sum(x_prev) + np.sum(u_prev) + np.sum(x_now))):
            return self.failed.copy()
        h = self.dt if dt is None else float(dt)
        if pred is None:
            pred = self.dyn.step(x_prev, u_prev, h)
        held = self.identifier.update(x_prev, u_prev, x_now, pred, dt=None if dt is None else h)
        failed = np.zeros(self.n, dtype=bool)
        for h in held:
            kind, j = self.identifier.describe(h)
            if kind == "off":
                failed[j] = True
        self.failed = failed
        return failed.copy()

    # ---- what was identified ------------------------------------------------------------------
    def estimate(self) -> dict[int, Estimate]:
        """``{thruster: Estimate(kind, value, confidence)}`` of the thrusters not healthy."""
        return self.identifier.estimate()

    def fault_estimate(self) -> dict[str, str]:
        """The contract's ``fault_estimate`` (``{"3": "off" | "on" | "scale:<F>"}``)."""
        return self.identifier.fault_estimate()

    def parameters(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        """What the plan needs from the held estimate, without the confidences:
        ``(on_force (n,) [N] (0: not stuck on), thrust_scale (n,) (1: not scaled; an "off"
        thruster stays 1 here, it is in the failed mask), mass_scale, inertia_scale)``."""
        return self.identifier.parameters()

    def vehicle_estimate(self) -> dict[str, Estimate]:
        """The identified mass and inertia factors (true / model), when they explain the residual."""
        return self.identifier.vehicle_estimate()

    def needs_excitation(self) -> np.ndarray:
        """``(n,)`` bool: thrusters whose off/scale state the recent residuals cannot tell."""
        return self.identifier.needs_excitation()

    @property
    def stuck_on(self) -> np.ndarray:
        """``(n,)`` bool: thrusters identified stuck on (not in the failed mask, see the module)."""
        s = np.zeros(self.n, dtype=bool)
        for j, e in self.estimate().items():
            s[j] = e.kind == "on"
        return s

    @property
    def eta(self) -> np.ndarray:
        """``(n,)`` thrust effectiveness under the estimate: 1 healthy, 0 off, the factor when
        scaled, ``nan`` stuck on (its thrust does not follow the command)."""
        e = np.ones(self.n)
        for j, est in self.estimate().items():
            e[j] = float("nan") if est.kind == "on" else est.value
        return e

    @property
    def H(self) -> np.ndarray:
        """``(n, n)`` information of the thrusters' off signatures over the window (noise units^2)."""
        _, E = self.identifier._stack()
        G = E[:, :self.n]
        return G.T @ G
