r"""Thruster fault and vehicle-parameter identification from one-step residuals (numpy only).

What the vehicle measures is its state and the commands it sent. Each control step the measured
velocity and body rate are compared with the model's one-step prediction from the previous
measurement and command. To first order over one period :math:`\Delta t` a thruster force error
``du`` (N, per thruster) shows as

.. math:: y_k = \begin{bmatrix} v - \hat v \\ \omega - \hat\omega \end{bmatrix}
          \approx \Delta t \begin{bmatrix} R(q) M_F / m \\ J^{-1} M_\tau \end{bmatrix} du
          = G_k\, du ,

and every hypothesis fixes a *signature*, the residual it predicts from the command ``u``:

=================  =========================================  ===================================
hypothesis          signature (column of the stacked fit)        parameters
=================  =========================================  ===================================
thruster j off      ``-G_j u_j`` (only when commanded)           none
thruster j on       ``G_j (F_j - u_j)`` (whatever the            ``F_j`` >= ``min_stuck_force``
                    command)
thruster j scale    ``G_j u_j`` times ``s - 1``                   ``s`` (thrust factor)
mass mismatch       ``[R M_F u / m; 0]`` times ``1/s_m - 1``      ``s_m`` = true mass / model mass
inertia mismatch    ``[0; J^-1 M_tau u]`` times ``1/s_J - 1``     ``s_J`` = true / model inertia
=================  =========================================  ===================================

Rows are normalized by the residual's noise scale (an absolute floor plus a relative model error
on the commanded acceleration), and the last ``window`` steps are stacked. A *hypothesis set*
(at most one fault per thruster, optionally the mass and inertia factors) is scored by a BIC-like
penalized misfit, ``RSS + sum of costs``: ``ln(rows)`` per fault and ``ln(rows)`` more per
fitted parameter, plus ``stuck_extra`` for a *stuck* thruster (off, or on with its fitted force):
it changes what the plan may use. So "j on" (a force fitted) costs ``ln(rows)`` more than "i off"
(none), and where the two fit alike (the opposite of a dead thruster, while that one alone is
commanded) the dead one is named. A held stuck-on force is credited its cost (below). The set is found by forward selection (each step adds the hypothesis
that lowers the score most) followed by backward elimination (a member whose removal lowers the
score goes); a step may also add two thrusters off together, searched exhaustively (an opposite
pair both off leaves a residual neither explains alone). Parameters must stay physical (a stuck
force >= ``min_stuck_force``, factors within ``scale_range`` / ``mass_range``). The most
parsimonious explanation therefore wins: a stuck-on thruster explains its residual with one
constant at any command, while its opposite ("canceller") stuck off explains it only in the steps
where the canceller happened to be commanded to exactly ``F_j - u_j``.

**Onset.** A step the held estimate leaves unexplained (squared residual above ``onset_energy``)
after at least ``onset_quiet`` explained ones starts the window afresh: a fault that began inside
the window is not stuck over all of it, so the steps before the onset would only blur the fit.
(After one explained step, as before, a wrong estimate from a short window restarted the window
at its next miss and was replaced by another from a window as short: four thrusters off from the
start were never named.) The fault began somewhere inside the onset step, so there a set explains
``phi`` times its signature, ``phi`` in [0, 1] fitted per set; alone in the window the onset step
is fitted for stuck-on thrusters only (over a partial step an off or scaled thruster is
confounded with the fraction, a stuck-on one only in its force, refitted at the next step; waiting
a step for these too put a stuck-on flight 0.1 m past its hold point), and a stuck-on name that
the same step's off explanation fits as well is not taken from it (the first step commanding a
dead thruster in earnest is an onset, and its opposite "on" is the same residual: the next step
decides). Fitted at the full amount, a stuck-on thruster's
partial first step made "its canceller off" the better explanation and the controller planned
without the thruster it needed; the onset step is also the one step before the controller answers
the fault, which tells "j on" from "its canceller off or scaled" by direction.

**Persistence and the held estimate.** The estimate changes only when a different set beats the
held one by more than ``hysteresis`` for ``confirm`` consecutive steps. The held set is kept while
it explains the window about as well (after a stuck-on onset the controller starts commanding
the canceller, and from then on "j on" and "canceller off" can fit the window equally; the onset
already told them apart, and the held force is not charged its parameter again). A held member that the window holds no evidence about (an off thruster
the controller no longer commands) is carried over.

**Excitation.** A thruster that is not commanded cannot show as off or scaled: its off/scale
hypotheses are only considered once the window holds at least ``min_info`` (noise units squared)
of its signature. :meth:`FaultIdentifier.needs_excitation` lists the thrusters whose state cannot
be judged from the window; a supervisor can command them briefly (a small opposed pair) to learn
it. (A stuck-on thruster is always visible: its signature does not depend on the command, except
when it is commanded at full thrust all the time.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .rotation import quat_to_rot

KINDS = ("off", "on", "scale")
#: the model's residual floors without navigation noise: velocity residual as an acceleration
#: [m/s^2] and rate residual [rad/s^2] (qpmpc.health.nav_noise_floors adds the stated noise)
ACCEL_FLOOR = 2e-3
ANG_ACCEL_FLOOR = 1e-2


class IdentificationError(ValueError):
    """A bad argument to the identification (names the argument and the problem)."""


@dataclass(frozen=True)
class Estimate:
    """One identified fault or parameter.

    Attributes:
        kind: ``"off"``, ``"on"`` or ``"scale"`` (thrusters); ``"scale"`` for mass and inertia.
        value: thrust factor for ``off`` (0) and ``scale``; the fitted stuck force [N] for ``on``;
            the true/model factor for mass and inertia.
        confidence: in (0, 1): ``1 / (1 + exp(-d/2))``, ``d`` the score gap (BIC units) to the
            best alternative explanation of this member (removing it, or replacing it by any
            other single hypothesis), i.e. the approximate posterior odds of the choice.
    """

    kind: str
    value: float
    confidence: float

    def label(self) -> str:
        """The contract's ``fault_estimate`` value of a thruster estimate: ``"off"``, ``"on"`` or
        ``"scale:<F>"``."""
        return f"scale:{self.value:.3g}" if self.kind == "scale" else self.kind


def _positive(name, v):
    v = float(v)
    if not (math.isfinite(v) and v > 0):
        raise IdentificationError(f"{name}: must be a finite number > 0, got {v!r}")
    return v


class FaultIdentifier:
    """Sliding-window, penalized least-squares choice among thruster fault hypotheses.

    Args:
        allocation: ``(6, n)`` ``[F_B; tau_B] = M u`` of the model.
        mass: model mass [kg]; inertia: model inertia ``(3, 3)`` [kg m^2].
        dt: control period [s] (the residual step; :meth:`update` takes another per step).
        window: steps stacked in the fit.
        accel_floor: velocity-residual noise floor, as an acceleration [m/s^2].
        ang_accel_floor: rate-residual noise floor [rad/s^2].
        rel_err: the model's relative error on the commanded acceleration [-].
        confirm: consecutive steps a new set must win before it is adopted. 1: the monitor's residual
            check holds after three unexplained steps, so the controller must name a stuck-off
            thruster (what it tells the monitor as ``believed_failed``) before that; with 3 it came
            at 0.6 s and a flyby that can fly on without thruster 0 was held at 0.4 s
            (tests/test_identify_monitor_race.py). The hysteresis and the held-set rule, not this
            count, keep the canceller of a stuck-on thruster (tests/test_identify.py).
        min_info: signature energy (noise units squared) a thruster's off/scale hypotheses need.
        max_faults: most thruster faults in one set.
        stuck_extra: extra cost of a stuck (off or on) member (score units).
        vehicle_params: also fit the mass and inertia factors.
        min_stuck_force: smallest force [N] of a stuck-on hypothesis (below it, "on" and "off"
            would be the same explanation).
        scale_range: plausible thrust factors of a scaled thruster.
        mass_range: plausible true/model factors of the mass and of the inertia (a factor outside
            is not a parameter mismatch: e.g. "infinite mass" would explain any thrusters off).
        onset_energy: one step's squared residual (noise units) under the held estimate above
            which the step is unexplained; the first of a run of such steps is an onset.
        onset_quiet: explained steps an unexplained one must follow to be an onset (start the
            window afresh); otherwise it joins the window.
    """

    def __init__(self, allocation, mass, inertia, dt, *, window: int = 30, accel_floor: float = ACCEL_FLOOR,
                 ang_accel_floor: float = ANG_ACCEL_FLOOR, rel_err: float = 0.02, confirm: int = 1, min_info: float = 9.0,
                 max_faults: int = 4, stuck_extra: float = 2.0, vehicle_params: bool = True,
                 onset_energy: float = 36.0, onset_quiet: int = 5, min_stuck_force: float = 0.05,
                 scale_range: tuple = (0.0, 1.5), mass_range: tuple = (0.25, 4.0)):
        M = np.asarray(allocation, dtype=float)
        if M.ndim != 2 or M.shape[0] != 6 or M.shape[1] < 1 or not np.all(np.isfinite(M)):
            raise IdentificationError(f"allocation: expected a finite (6, n) matrix, got shape {M.shape}")
        n = M.shape[1]
        J = np.asarray(inertia, dtype=float)
        if J.shape != (3, 3) or not np.all(np.isfinite(J)):
            raise IdentificationError(f"inertia: expected a finite (3, 3) matrix, got shape {J.shape}")
        self.n = n
        self.mass = _positive("mass", mass)
        self.dt = _positive("dt", dt)
        for name, v in (("window", window), ("confirm", confirm), ("max_faults", max_faults), ("onset_quiet", onset_quiet)):
            if not (isinstance(v, (int, np.integer)) and v >= 1):
                raise IdentificationError(f"{name}: must be an integer >= 1, got {v!r}")
        self.window = int(window)
        self.confirm = int(confirm)
        self.onset_quiet = int(onset_quiet)
        self.max_faults = int(max_faults)
        self.accel_floor = _positive("accel_floor", accel_floor)
        self.ang_accel_floor = _positive("ang_accel_floor", ang_accel_floor)
        self.rel_err = float(rel_err)
        if not (math.isfinite(self.rel_err) and self.rel_err >= 0):
            raise IdentificationError(f"rel_err: must be a finite number >= 0, got {rel_err!r}")
        self.min_info = _positive("min_info", min_info)
        self.stuck_extra = float(stuck_extra)
        self.min_stuck_force = _positive("min_stuck_force", min_stuck_force)
        for name, rng, lo_min in (("scale_range", scale_range, 0.0), ("mass_range", mass_range, 1e-9)):
            lo, hi = (float(v) for v in rng)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo_min <= lo < 1.0 < hi):
                raise IdentificationError(f"{name}: expected (low, high) with {lo_min:g} <= low < 1 < high, got {rng!r}")
        self.scale_range = (float(scale_range[0]), float(scale_range[1]))
        self.mass_range = (float(mass_range[0]), float(mass_range[1]))
        self.vehicle_params = bool(vehicle_params)
        self.onset_energy = _positive("onset_energy", onset_energy)
        self._M = M
        self.MF_m = M[:3] / self.mass
        self.JinvMt = np.linalg.solve(J, M[3:])
        # hypothesis ids: [0, n) off j, [n, 2n) on j, [2n, 3n) scale j, 3n mass, 3n + 1 inertia.
        # Columns of the stacked fit: [0, n) the off signature -G_j u_j; [n, 2n) G_j (a unit
        # constant force: "on j" is the off signature plus F_j times this column); then the
        # scale, mass and inertia columns (one unit of their parameter).
        self.H = 3 * n + 2
        self.MASS, self.INERTIA = 3 * n, 3 * n + 1
        self._thr = np.array([self._thruster(h) for h in range(self.H)])  # what each hypothesis is about
        self.reset()

    # ---- state --------------------------------------------------------------------------------
    def set_mass(self, mass: float) -> None:
        """The model mass from now on [kg] (a vehicle burning propellant: the signatures of the
        steps to come use it; those in the window keep the mass they were formed with)."""
        self.mass = _positive("mass", mass)
        self.MF_m = self._M[:3] / self.mass

    def reset(self) -> None:
        """Forget the window and the estimate."""
        K, n = self.window, self.n
        self._Y = np.zeros((K, 6))
        self._E = np.zeros((K, 6, self.H))
        self._k = 0  # steps folded in
        self._start = 0  # first step of the window (the onset of the current unexplained run)
        self._onset = False  # _start is an onset step (a fault may have begun inside it)
        self._y0 = self._E0 = None  # that step's residual and signatures, kept out of the stack
        self._quiet = self.onset_quiet  # consecutive steps the held estimate explained
        self.held: tuple = ()
        self._theta: dict[int, float] = {}
        self._cand: tuple | None = None
        self._cand_count = 0
        self.steps_to_adopt = 0
        self._info = np.zeros(self.H)
        self._cross = np.zeros(n)
        self._conf_cache: dict | None = None
        self.last_rss = 0.0
        self.rows = 0
        self._n = n

    # ---- one step -----------------------------------------------------------------------------
    def update(self, x_prev, u_prev, x_now, pred, dt: float | None = None) -> tuple:
        """Fold in one step (``pred``: the model's one-step prediction of ``x_now`` from
        ``x_prev`` and ``u_prev``) and return the held hypothesis set (ids, see :meth:`describe`).
        Non-finite input is skipped (no residual from it)."""
        x_prev = np.asarray(x_prev, dtype=float)
        u = np.asarray(u_prev, dtype=float)
        x_now = np.asarray(x_now, dtype=float)
        pred = np.asarray(pred, dtype=float)
        if u.shape != (self.n,):
            raise IdentificationError(f"u_prev: expected {self.n} thruster forces, got shape {u.shape}")
        if not (np.all(np.isfinite(x_prev)) and np.all(np.isfinite(u)) and np.all(np.isfinite(x_now))
                and np.all(np.isfinite(pred))):
            return self.held
        h = self.dt if dt is None else float(dt)
        n = self.n
        q0, q1 = x_prev[3:7], x_now[3:7]
        n0, n1 = float(np.linalg.norm(q0)), float(np.linalg.norm(q1))
        if not (n0 > 0 and n1 > 0):
            return self.held
        # a body-fixed force error acts along the attitude of the whole step (trapezoid)
        R = 0.5 * (quat_to_rot(q0 / n0) + quat_to_rot(q1 / n1))
        aF = self.MF_m @ u
        aT = self.JinvMt @ u
        sv = h * (self.accel_floor + self.rel_err * float(np.linalg.norm(aF)))
        sw = h * (self.ang_accel_floor + self.rel_err * float(np.linalg.norm(aT)))
        G = np.empty((6, n))
        G[:3] = (h / sv) * (R @ self.MF_m)
        G[3:] = (h / sw) * self.JinvMt
        i = self._k % self.window
        self._Y[i, :3] = (x_now[7:10] - pred[7:10]) / sv
        self._Y[i, 3:] = (x_now[10:13] - pred[10:13]) / sw
        E = self._E[i]
        E[:, :n] = -G * u
        E[:, n:2 * n] = G
        E[:, 2 * n:3 * n] = G * u
        E[:3, self.MASS] = G[:3] @ u
        E[3:, self.MASS] = 0.0
        E[:3, self.INERTIA] = 0.0
        E[3:, self.INERTIA] = G[3:] @ u
        self._k += 1
        self._conf_cache = None
        # a step the held estimate does not explain, after at least `confirm` steps it did, is an
        # onset; the fit then looks only at the steps since (a fault that began inside the window
        # is not stuck over all of it)
        e = self._Y[i] - self._explained(E)
        if float(e @ e) > self.onset_energy:
            if self._quiet >= self.onset_quiet:
                self._start = self._k - 1
                self._onset = True
            self._quiet = 0
        else:
            self._quiet += 1
        self._select(lone=self._onset and self._k - self._start == 1)
        return self.held

    def _explained(self, E) -> np.ndarray:
        """The held estimate's predicted residual for one step's signature block ``E`` (6, H)."""
        n = self.n
        out = np.zeros(6)
        for h in self.held:
            if h < n:
                out += E[:, h]
            elif h < 2 * n:
                out += E[:, h - n] + self._theta.get(h, 0.0) * E[:, h]
            else:
                out += self._theta.get(h, 0.0) * E[:, h]
        return out

    # ---- the fit ------------------------------------------------------------------------------
    def _stack(self):
        """The window (the last ``window`` steps, none before the current run's onset) stacked,
        the onset step apart.

        A fault begins somewhere inside a step, so over the onset step a stuck thruster acted
        for an unknown fraction ``phi`` of the period, which no constant explains: once a step
        after it is in, the onset step is kept out of the stack (``self._y0``, ``self._E0``) and
        a set explains ``phi`` times its signature there, ``phi`` in [0, 1] fitted per set
        (:meth:`_onset_misfit`). Stacked at the full amount with the steps after it, a stuck-on
        thruster's partial first step made "its canceller off" plus a stuck-on neighbour and an
        inertia factor fit better than "it on" (census flights named cancellers failed at the
        monitor's trigger); left out, one full step cannot tell "j on" from "its canceller
        scaled", and the onset step, before the controller answers the fault, can (by its
        direction, not its amount). Alone in the window the onset step is not fitted at all
        (:meth:`update`).
        """
        self._y0 = self._E0 = None
        start = self._start
        if self._onset and self._k - self._start >= 2 and self._k - self._start <= self.window:
            i0 = self._start % self.window
            self._y0, self._E0 = self._Y[i0].copy(), self._E[i0].copy()
            start += 1
        K = min(self._k - start, self.window)
        idx = (self._k - 1 - np.arange(K)) % self.window
        return self._Y[idx].reshape(-1), self._E[idx].reshape(-1, self.H)

    def _cost(self, h: int) -> float:
        pen = math.log(max(self.rows, 2))
        if h < self.n:
            return pen + self.stuck_extra  # off
        if h < 2 * self.n:
            return 2.0 * pen + self.stuck_extra  # on, and its stuck force
        return 2.0 * pen  # a fault and its parameter

    def _fit(self, S, Y, E):
        """Residual vector, RSS and free parameters of set ``S`` (RSS inf: a stuck force <= 0)."""
        n = self.n
        fixed = [h if h < n else h - n for h in S if h < 2 * n]
        free = [h for h in S if h >= n]
        r = Y - E[:, fixed].sum(axis=1) if fixed else Y.copy()
        theta = {}
        if free:
            A = E[:, free]
            th, *_ = np.linalg.lstsq(A, r, rcond=None)
            r = r - A @ th
            theta = {h: float(t) for h, t in zip(free, th)}
            if not all(self._plausible(h, t) for h, t in theta.items()):
                return r, math.inf, theta
        rss = float(r @ r)
        if self._y0 is not None:
            rss += float(self._onset_misfit(self._onset_sig(S, theta)[:, None])[0])
        return r, rss, theta

    def _onset_sig(self, S, theta) -> np.ndarray:
        """``(6,)`` set ``S``'s signature (parameters ``theta``) over the onset step."""
        n, E0 = self.n, self._E0
        s0 = np.zeros(6)
        for h in S:
            if h < n:
                s0 += E0[:, h]
            elif h < 2 * n:
                s0 += E0[:, h - n] + theta.get(h, 0.0) * E0[:, h]
            else:
                s0 += theta.get(h, 0.0) * E0[:, h]
        return s0

    def _onset_misfit(self, sig) -> np.ndarray:
        """Onset-step misfit of each column of ``sig`` (6, m): ``min over phi in [0, 1]`` of
        ``|y0 - phi sig|^2`` (the fault acted for a fraction ``phi`` of the step)."""
        y0 = self._y0
        a = y0 @ sig
        b = np.einsum("ij,ij->j", sig, sig)
        phi = np.clip(np.divide(a, b, out=np.zeros_like(a), where=b > 1e-12), 0.0, 1.0)
        return float(y0 @ y0) - 2.0 * phi * a + phi * phi * b

    def _plausible(self, h: int, t: float) -> bool:
        """Parameter ``t`` of hypothesis ``h`` within its physical range."""
        if h < 2 * self.n:
            return t >= self.min_stuck_force
        if h < 3 * self.n:
            return self.scale_range[0] <= 1.0 + t <= self.scale_range[1]
        lo, hi = self.mass_range
        return 1.0 / hi - 1.0 <= t <= 1.0 / lo - 1.0  # t = 1/s - 1

    def _score(self, S, Y, E):
        r, rss, theta = self._fit(S, Y, E)
        return rss + sum(self._cost(h) for h in S), r, theta

    def _allowed(self) -> np.ndarray:
        n = self.n
        ok = np.ones(self.H, dtype=bool)
        info = self._info
        ok[:n] = info[:n] >= self.min_info
        ok[n:2 * n] = info[n:2 * n] >= self.min_info
        ok[2 * n:3 * n] = info[2 * n:3 * n] >= self.min_info
        if self.vehicle_params:
            ok[self.MASS] = info[self.MASS] >= self.min_info
            ok[self.INERTIA] = info[self.INERTIA] >= self.min_info
        else:
            ok[self.MASS] = ok[self.INERTIA] = False
        return ok

    def _thruster(self, h: int) -> int:
        return h % self.n if h < 3 * self.n else -1 - (h - 3 * self.n)  # mass -1, inertia -2

    def _conflicts(self, S, h) -> bool:
        t = self._thruster(h)
        return any(self._thruster(g) == t for g in S)

    def _gains(self, r, E, S, allowed, theta=None, pairs=False):
        """Approximate score change of adding each hypothesis to ``S`` (residual ``r``, the
        members' parameters ``theta``; those are not refitted here). ``pairs``: also the pair
        moves' gains (``_pair_onset``, ``_on_pair``), which only the forward selection reads
        (the costliest part: n^2 onset misfits and the stuck-on pair solve)."""
        n = self.n
        v = E.T @ r
        d = self._info
        gain = np.full(self.H, -np.inf)
        gain[:n] = 2 * v[:n] - d[:n]
        with np.errstate(divide="ignore", invalid="ignore"):
            w = v[n:2 * n] - self._cross  # (r - off signature) . G_j
            F = w / d[n:2 * n]
            gain[n:2 * n] = np.where((d[n:2 * n] > 0) & (F >= self.min_stuck_force), gain[:n] + w * F, -np.inf)
            free = slice(2 * n, self.H)
            th = v[free] / np.where(d[free] > 0, d[free], 1.0)
            ok = (d[free] > 0) & np.array([self._plausible(2 * n + i, t) for i, t in enumerate(th)])
            gain[free] = np.where(ok, v[free] * th, -np.inf)
            if self._y0 is not None:
                # the onset step: each addition's signature there, at the parameter it would get
                E0 = self._E0
                s0 = self._onset_sig(S, theta or {})
                add = np.zeros((6, self.H))
                add[:, :n] = E0[:, :n]
                add[:, n:2 * n] = E0[:, :n] + np.where(np.isfinite(F), F, 0.0) * E0[:, n:2 * n]
                add[:, free] = np.where(np.isfinite(th), th, 0.0) * E0[:, free]
                m0 = self._onset_misfit(s0[:, None])[0]
                m_add = self._onset_misfit(s0[:, None] + add)
                gain += m0 - m_add
                if pairs:
                    # for the pair move (_fresh): its onset misfit is not the sum of the singles'
                    on = s0[:, None, None] + add[:, :n, None] + add[:, None, :n]
                    m_pair = self._onset_misfit(on.reshape(6, n * n)).reshape(n, n)
                    self._pair_onset = m_add[:n, None] + m_add[None, :n] - m0 - m_pair
            elif pairs:
                self._pair_onset = None
        gain -= self._costs()
        ok = allowed.copy()
        if S:
            ok &= ~np.isin(self._thr, self._thr[list(S)])
        gain[~ok] = -np.inf
        if pairs:
            self._on_pair = self._on_pair_gains(v, S, ok, theta)
        return gain

    def _on_pair_gains(self, v, S, ok, theta) -> np.ndarray:
        """``(n, n)`` approximate score change of adding two thrusters stuck on together, each
        force fitted jointly (two stuck on along one direction make a force without torque,
        which neither explains alone, while "their two opposites off" does once the controller
        leans on those: the pair move keeps that from winning by default)."""
        n = self.n
        voff, von = v[:n], v[n:2 * n]
        Goo, Gnn, Gno = self._Goff, self._Gon, self._Gonoff
        do, dn, cr = np.diag(Goo), np.diag(Gnn), np.diag(Gno)
        red = 2.0 * (voff[:, None] + voff[None, :]) - (do[:, None] + do[None, :] + 2.0 * Goo)
        wa = von[:, None] - cr[:, None] - Gno  # (a, b): G_a . (r - off_a - off_b)
        wb = wa.T
        da, db = dn[:, None], dn[None, :]
        det = da * db - Gnn * Gnn
        good = det > 1e-9 * da * db
        with np.errstate(divide="ignore", invalid="ignore"):
            Fa = np.where(good, (db * wa - Gnn * wb) / det, 0.0)
            Fb = np.where(good, (da * wb - Gnn * wa) / det, 0.0)
        gain = red + wa * Fa + wb * Fb
        if self._y0 is not None:
            E0 = self._E0
            s0 = self._onset_sig(S, theta or {})
            sig = (s0[:, None, None] + E0[:, :n, None] + E0[:, None, :n]
                   + Fa[None] * E0[:, n:2 * n, None] + Fb[None] * E0[:, None, n:2 * n])
            m0 = self._onset_misfit(s0[:, None])[0]
            gain = gain + m0 - self._onset_misfit(sig.reshape(6, n * n)).reshape(n, n)
        gain -= 2.0 * self._costs()[n]
        on_ok = ok[n:2 * n]
        valid = good & (Fa >= self.min_stuck_force) & (Fb >= self.min_stuck_force) & on_ok[:, None] & on_ok[None, :]
        np.fill_diagonal(valid, False)
        return np.where(valid, gain, -np.inf)

    def _costs(self) -> np.ndarray:
        pen = math.log(max(self.rows, 2))
        c = np.full(self.H, 2.0 * pen)
        c[:self.n] = pen + self.stuck_extra
        c[self.n:2 * self.n] = 2.0 * pen + self.stuck_extra
        return c

    def _fresh(self, Y, E, allowed):
        S: list = []
        score, r, theta = self._score(S, Y, E)
        n_th = 0
        n = self.n
        while True:
            gain = self._gains(r, E, S, allowed, theta, pairs=n_th + 2 <= self.max_faults)
            if n_th >= self.max_faults:
                gain[:3 * n] = -np.inf
            h = int(np.argmax(gain))
            move = [h]
            best = gain[h]
            # two thrusters off together (an opposite pair both off cancels to a residual neither
            # explains alone): exhaustive over the pairs of off hypotheses
            if n_th + 2 <= self.max_faults:
                g = gain[:n]
                ok = np.isfinite(g)
                if ok.sum() >= 2:
                    P = g[:, None] + g[None, :] - 2.0 * self._Goff
                    if self._pair_onset is not None:
                        P = P + self._pair_onset
                    P[~ok, :] = -np.inf
                    P[:, ~ok] = -np.inf
                    np.fill_diagonal(P, -np.inf)
                    a_, b_ = np.unravel_index(int(np.argmax(P)), P.shape)
                    if P[a_, b_] > best:
                        move, best = [int(a_), int(b_)], P[a_, b_]
                Q = self._on_pair
                a_, b_ = np.unravel_index(int(np.argmax(Q)), Q.shape)
                if Q[a_, b_] > best:
                    move, best = [n + int(a_), n + int(b_)], Q[a_, b_]
            if not best > 0:
                break
            T = S + move
            s2, r2, th2 = self._score(T, Y, E)
            if not s2 < score:
                break
            S, score, r, theta = T, s2, r2, th2
            n_th += sum(m < 3 * n for m in move)
        # backward elimination
        changed = True
        while changed and S:
            changed = False
            for h in list(S):
                T = [g for g in S if g != h]
                s2, r2, _ = self._score(T, Y, E)
                if s2 < score:
                    S, score, r, changed = T, s2, r2, True
                    break
        return tuple(sorted(S)), score

    def _select(self, lone: bool = False) -> None:
        """Choose the held set from the window. ``lone``: the window is the onset step alone,
        where only stuck-on hypotheses are open (see the module: over a partial step an off or
        scaled thruster is confounded with the fraction, a stuck-on one only in its force)."""
        Y, E = self._stack()
        self.rows = Y.size + (6 if self._y0 is not None else 0)
        self._info = np.einsum("ij,ij->j", E, E)
        self._cross = np.einsum("ij,ij->j", E[:, :self.n], E[:, self.n:2 * self.n])
        self._Goff = E[:, :self.n].T @ E[:, :self.n]
        self._Gon = E[:, self.n:2 * self.n].T @ E[:, self.n:2 * self.n]
        self._Gonoff = E[:, self.n:2 * self.n].T @ E[:, :self.n]
        allowed = self._allowed()
        if lone:
            allowed[:self.n] = False
            allowed[2 * self.n:] = False
            # a thruster held off or scaled is not renamed stuck on by one partial step: over it
            # the off thruster's opposite going dead looks the same (four off from the start: the
            # fallback's first burn on dead thruster 2 named "0 on", which displaced "0 off"; the
            # next step kept "2 off" alone and a vehicle with 0 dead was certified healthy)
            for h in self.held:
                if h < self.n or 2 * self.n <= h < 3 * self.n:
                    allowed[self.n + self._thruster(h)] = False
        # held members the window says nothing about are carried over, not judged
        judged = tuple(h for h in self.held if allowed[h] or (self.n <= h < 2 * self.n))
        carried = tuple(h for h in self.held if h not in judged)
        fresh, s_fresh = self._fresh(Y, E, allowed)
        if lone and fresh != judged:
            # only stuck-on hypotheses are open here; one the same step's off explanation fits
            # as well is not taken from it (the first step commanding a dead thruster named its
            # opposite stuck on: recovery campaign row 62, 0 and 9 off, "2 on"; a healthy
            # thruster doubted, then certified off because nothing could cancel its pulse). The
            # next step, with every hypothesis open, decides.
            off_ok = self._allowed()
            off_ok[self.n:] = False
            off_fresh, s_off = self._fresh(Y, E, off_ok)
            if off_fresh and s_off <= s_fresh:
                fresh, s_fresh = judged, -math.inf
        s_held, _, _ = self._score(list(judged), Y, E)
        # a held factor (thrust scale, mass, inertia) paid its parameter's cost when adopted: it
        # goes when the window speaks against it, not when the window merely says little (a
        # scaled thruster the plan stops using would otherwise be dropped, then found again)
        s_held -= sum(self._cost(h) for h in judged if h >= 2 * self.n)
        # so did a held stuck-on force: the canceller case (after the onset the plan commands the
        # canceller to F_j - u_j, and "j on" and "canceller off" fit alike) keeps the held "on"
        pen = math.log(max(self.rows, 2))
        s_held -= pen * sum(1 for h in judged if self.n <= h < 2 * self.n)
        if s_held <= s_fresh + pen or fresh == judged:  # hysteresis: one parameter's cost
            self._cand, self._cand_count = None, 0
            chosen = judged
        else:
            if fresh == self._cand:
                self._cand_count += 1
            else:
                self._cand, self._cand_count = fresh, 1
            chosen = fresh if self._cand_count >= self.confirm else judged
            if chosen == fresh:
                self._cand, self._cand_count = None, 0
        new = tuple(sorted(chosen + tuple(h for h in carried if not self._conflicts(chosen, h))))
        _, rss, theta = self._fit(list(chosen), Y, E)
        self.last_rss = rss
        for h, t in theta.items():
            self._theta[h] = t
        self._theta = {h: t for h, t in self._theta.items() if h in new}
        self.held = new

    # ---- reading the estimate ----------------------------------------------------------------
    def describe(self, h: int) -> tuple[str, int | str]:
        """``(kind, thruster index | "mass" | "inertia")`` of hypothesis id ``h``."""
        n = self.n
        if h < n:
            return "off", h
        if h < 2 * n:
            return "on", h - n
        if h < 3 * n:
            return "scale", h - 2 * n
        return "scale", "mass" if h == self.MASS else "inertia"

    def _value(self, h: int) -> float:
        kind, _ = self.describe(h)
        if kind == "off":
            return 0.0
        t = self._theta.get(h, 0.0)
        if kind == "on":
            return float(t)
        if h < 3 * self.n:
            return 1.0 + t
        return 1.0 / (1.0 + t) if 1.0 + t > 0 else float("inf")

    def _confidences(self) -> dict:
        if self._conf_cache is not None:
            return self._conf_cache
        out = {}
        if self._k and self.held:
            Y, E = self._stack()
            allowed = self._allowed()
            S = [h for h in self.held if allowed[h] or (self.n <= h < 2 * self.n)]
            base, _, _ = self._score(S, Y, E)
            for h in self.held:
                if h not in S:
                    out[h] = float("nan")  # carried without evidence in the window
                    continue
                T = [g for g in S if g != h]
                alt, r, th = self._score(T, Y, E)
                gain = self._gains(r, E, T, allowed, th)
                gain[h] = -np.inf
                if h < self.n:
                    gain[2 * self.n + h] = -np.inf  # its scale nests "off" (s = 0): not an alternative
                best = float(np.max(gain))
                if math.isfinite(best) and best > 0:
                    alt = min(alt, alt - best)
                d = alt - base
                if self.n <= h < 2 * self.n:
                    d += math.log(max(self.rows, 2))  # a held force is credited its cost (_select)
                out[h] = float(1.0 / (1.0 + math.exp(-min(max(d, -700.0), 700.0) / 2.0)))
        self._conf_cache = out
        return out

    def estimate(self) -> dict:
        """``{thruster index: Estimate}`` of the held thruster faults (healthy ones absent)."""
        conf = self._confidences()
        out = {}
        for h in self.held:
            kind, j = self.describe(h)
            if isinstance(j, int):
                out[j] = Estimate(kind, self._value(h), conf.get(h, float("nan")))
        return out

    def parameters(self) -> tuple:
        """``(on_force (n,), thrust_scale (n,), mass_scale, inertia_scale)`` of the held set
        (0 / 1 / 1 / 1 where nothing is held); cheap (no confidences)."""
        on = np.zeros(self.n)
        scale = np.ones(self.n)
        ms = js = 1.0
        for h in self.held:
            kind, j = self.describe(h)
            if kind == "on":
                on[j] = max(self._value(h), 0.0)
            elif kind == "scale":
                v = self._value(h)
                if j == "mass":
                    ms = v
                elif j == "inertia":
                    js = v
                else:
                    scale[j] = v
        return on, scale, ms, js

    def vehicle_estimate(self) -> dict:
        """``{"mass_scale": Estimate, "inertia_scale": Estimate}`` for those identified (true/model)."""
        conf = self._confidences()
        out = {}
        for h, name in ((self.MASS, "mass_scale"), (self.INERTIA, "inertia_scale")):
            if h in self.held:
                out[name] = Estimate("scale", self._value(h), conf.get(h, float("nan")))
        return out

    def fault_estimate(self) -> dict:
        """The contract's ``fault_estimate``: ``{"3": "off" | "on" | "scale:<F>"}``."""
        out = {}
        for j, e in sorted(self.estimate().items()):
            out[str(j)] = e.label()
        return out

    def needs_excitation(self) -> np.ndarray:
        """Thrusters whose off/scale state the window cannot judge (commanded too little to show
        in a residual) and that are not already identified: a supervisor may excite them."""
        n = self.n
        low = self._info[:n] < self.min_info if self._k else np.ones(n, dtype=bool)
        known = np.zeros(n, dtype=bool)
        for h in self.held:
            j = self._thruster(h)
            if j >= 0:
                known[j] = True
        return low & ~known

    def information(self) -> np.ndarray:
        """``(n,)`` signature energy of each thruster's off hypothesis in the window (noise units^2)."""
        return self._info[:self.n].copy()
