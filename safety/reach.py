r"""Reachability: can the vehicle still stop, how far does it go before it does, and is that clear?

Thrusters have three health states: healthy (any force in ``[0, f_max]``), failed off (0 N) and
stuck on (``f_max``, a forced contribution that the healthy ones must cancel). Capabilities are
linear programs over the healthy thrusters (HiGHS, each LP solved and accepted as
``scipy.optimize.linprog(method="highs")`` does, by the HiGHS build linprog runs; see the notes at
``_Program``):

.. math::
    a(d) = \frac{1}{m} \max \{\alpha : M_F u = \alpha d,\ M_\tau u = 0,\ u \in U\}

is the deceleration the vehicle can give along the body direction ``d`` without any torque
(``U`` the per-thruster bounds, stuck-on ones fixed at ``f_max``). A straight stop against the
velocity takes

.. math:: s = |v| (t_{lat} + t_{turn}) + \frac{|v|^2}{2 \kappa a}

with ``t_lat`` one control period, ``kappa = REACH_DECEL_FACTOR``, and either no turn
(``d = -v_B/|v_B|``) or a turn first (a rest-to-rest rotation at a conservative angular
acceleration with the rate capped at ``FALLBACK_MAX_RATE_RADPS``, coasting meanwhile: the profile
the fallback flies), whichever is shorter. Turns are only planned with *clean*
torque (both signs at zero net force, so the turn leaves the velocity alone): to the best of a
table of body directions when all three axes are clean, and on request (``axis_turns``) about
each clean principal axis. The braking path is the segment of that length along the current
velocity; the monitor sweeps the vehicle sphere along it through the FCL world.

This module uses no MPC code and no OSQP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import os
import threading
from collections import OrderedDict

import numpy as np
from scipy.optimize import linprog, nnls

from qpmpc.rotation import quat_to_rot
from qpmpc.vehicle import Vehicle

from . import margins

_EPS_FORCE = 1e-7  # [N] below this an LP optimum counts as zero


# ---- health masks -----------------------------------------------------------------------------

def health_masks(vehicle: Vehicle, healthy=None, stuck_on=None) -> tuple[np.ndarray, np.ndarray]:
    """Checked boolean masks ``(healthy, stuck_on)`` of length ``n``.

    ``healthy=None`` means all healthy; ``stuck_on=None`` none stuck on. A stuck-on thruster is
    never healthy (its mask entry is cleared).

    Raises:
        ValueError: a mask has the wrong length or non-boolean-like entries.
    """
    n = vehicle.n_thrusters
    h = _mask("healthy_mask", healthy, n, default=True)
    s = _mask("stuck_on_mask", stuck_on, n, default=False)
    return h & ~s, s


def _mask(name: str, m, n: int, *, default: bool) -> np.ndarray:
    if m is None:
        return np.full(n, default, dtype=bool)
    a = np.asarray(m)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected {n} entries (one per thruster), got shape {a.shape}")
    if a.dtype != bool:
        if not np.all(np.isin(a, (0, 1))):
            raise ValueError(f"{name}: entries must be booleans (or 0/1), got {a.tolist()}")
        a = a.astype(bool)
    return a.copy()


def thrust_bounds(vehicle: Vehicle, healthy=None, stuck_on=None) -> tuple[np.ndarray, np.ndarray]:
    """Per-thruster force bounds ``(lo, hi)`` [N]: healthy ``[0, f_max]``, off ``[0, 0]``,
    stuck on ``[f_max, f_max]``."""
    h, s = health_masks(vehicle, healthy, stuck_on)
    f = vehicle.f_max
    lo = np.where(s, f, 0.0)
    hi = np.where(h | s, f, 0.0)
    return lo, hi


# ---- linear programs ---------------------------------------------------------------------------
#
# Every LP here is what ``scipy.optimize.linprog(method="highs")`` would solve, solved the way it
# does it, minus its ~2 ms of input checking and conversion per call (these LPs have 13 variables):
# the same HiGHS build (scipy's own binding, ``scipy.optimize._highspy._core``, which linprog
# calls), the same options (presolve on, dual simplex, no output), the same model (the matrix's
# non-zeros column by column), a cold start every time, and linprog's acceptance: an optimal model
# status, a finite solution, and the bounds and equalities met within linprog's
# ``sqrt(1e-9) * 10`` (its ``_check_result``); anything else is "no optimum" (``None``), as
# linprog's non-zero status was. Not another HiGHS (e.g. highspy's): a different version answers
# differently where an LP is feasible only within the tolerances (a stuck-on wrench cancelled
# only up to 1e-9 N), and "infeasible" there is the conservative answer the monitor relied on.
# Where scipy's binding is missing or has changed, every LP goes through linprog itself (slower,
# the same answers). The per-step deceleration LP keeps its model per (allocation, bounds) and
# only replaces the direction's column. tests/test_monitor_speed_equivalence.py compares with
# linprog and checks that the fast path is the one in use.

#: linprog's tolerance for accepting HiGHS's optimum (scipy.optimize._linprog_util._check_result)
_ACCEPT_TOL = math.sqrt(1e-9) * 10


def _scipy_highs():
    """scipy's own HiGHS binding (the build linprog runs), or ``None`` when it is not there as
    expected (then :class:`_Program` uses linprog)."""
    try:
        from scipy.optimize._highspy import _core as core
        h = core._Highs()
    except Exception:  # noqa: BLE001 - a private module: any change means "not available"
        return None
    names = ("HighsLp", "MatrixFormat", "HighsStatus", "HighsModelStatus", "kHighsInf")
    methods = ("setOptionValue", "passModel", "clearSolver", "run", "getModelStatus", "getSolution",
               "getObjectiveValue")
    if not all(hasattr(core, a) for a in names) or not all(hasattr(h, m) for m in methods):
        return None
    return core


_HIGHS = _scipy_highs()
#: linprog's options for method="highs" (scipy.optimize._linprog_highs), the defaults it passes
_HIGHS_OPTIONS = (("presolve", "on"), ("simplex_strategy", 1), ("highs_debug_level", 0),
                  ("log_to_console", False), ("output_flag", False))


class _Program:
    """``min c^T z`` subject to ``A z = b`` and ``lo <= z <= hi`` in a HiGHS instance of its own.

    :meth:`replace_last_column` swaps the last column (its matrix entries; cost and bounds stay)
    and passes the whole model again, so one instance serves a family of LPs that differ only
    there, each solved as a fresh model."""

    __slots__ = ("_h", "_lp", "_ok", "_c", "_A", "_b", "_lo", "_hi", "_lo_tol", "_hi_tol", "_head", "_j")

    def __init__(self, c, A, b, lo, hi):
        c = np.asarray(c, dtype=float)
        n = c.size
        A = np.zeros((0, n)) if A is None else np.asarray(A, dtype=float).reshape(-1, n)
        self._c, self._A = c, A.copy()
        self._b = np.zeros(A.shape[0]) if b is None else np.asarray(b, dtype=float).reshape(A.shape[0])
        self._lo = np.asarray(lo, dtype=float)
        self._hi = np.asarray(hi, dtype=float)
        self._lo_tol = self._lo - _ACCEPT_TOL
        self._hi_tol = self._hi + _ACCEPT_TOL
        self._j = n - 1
        if _HIGHS is None:
            self._h = None
            return
        inf = _HIGHS.kHighsInf
        lp = _HIGHS.HighsLp()
        lp.num_col_, lp.num_row_ = n, A.shape[0]
        lp.col_cost_ = c
        lp.col_lower_ = np.maximum(self._lo, -inf)
        lp.col_upper_ = np.minimum(self._hi, inf)
        lp.row_lower_ = self._b
        lp.row_upper_ = self._b
        start, index, value = [0], [], []
        for j in range(n):  # column-wise non-zeros in row order, as linprog's CSC matrix
            rows = np.flatnonzero(A[:, j])
            index.extend(int(i) for i in rows)
            value.extend(float(v) for v in A[rows, j])
            start.append(len(index))
        self._head = (start[:-1], index[:start[-2]], value[:start[-2]]) if n else ([], [], [])
        m = lp.a_matrix_
        m.format_ = _HIGHS.MatrixFormat.kColwise
        m.num_col_, m.num_row_ = n, A.shape[0]
        m.start_, m.index_, m.value_ = start, index, value
        self._lp = lp
        h = _HIGHS._Highs()
        for name, value in _HIGHS_OPTIONS:
            h.setOptionValue(name, value)
        self._h = h
        self._pass()

    def _pass(self) -> None:
        # as linprog: a warning (e.g. |entries| below HiGHS's small_matrix_value, which it drops)
        # is accepted, an error means no optimum
        self._ok = self._h.passModel(self._lp) != _HIGHS.HighsStatus.kError

    def replace_last_column(self, col: np.ndarray) -> None:
        """The last column of ``A`` becomes ``col`` (zeros not stored, as in a fresh model)."""
        col = np.asarray(col, dtype=float)
        if self._h is None:
            self._A[:, self._j] = col
            return
        rows = np.flatnonzero(col)
        start, index, value = self._head
        index = index + rows.tolist()
        m = self._lp.a_matrix_
        m.start_ = start + [len(index)]
        m.index_ = index
        m.value_ = value + col[rows].tolist()
        self._A[:, self._j] = col
        self._pass()

    def minimum(self) -> float | None:
        """The optimal value, or ``None`` when HiGHS finds none (infeasible, unbounded, a limit)
        or its answer fails linprog's acceptance test."""
        h = self._h
        if h is None:  # scipy's binding is not there: linprog itself
            res = linprog(self._c, A_eq=self._A if self._A.shape[0] else None, b_eq=self._b if self._A.shape[0] else None,
                          bounds=list(zip(self._lo, self._hi)), method="highs")
            return float(res.fun) if res.status == 0 else None
        if not self._ok:
            return None
        h.clearSolver()  # a cold start: the answer does not depend on earlier solves
        if h.run() == _HIGHS.HighsStatus.kError or h.getModelStatus() != _HIGHS.HighsModelStatus.kOptimal:
            return None
        x = np.array(h.getSolution().col_value, dtype=float)
        fun = float(h.getObjectiveValue())
        if x.shape != self._c.shape or np.isnan(x).any() or math.isnan(fun):
            return None
        if not ((x >= self._lo_tol).all() and (x <= self._hi_tol).all()):
            return None
        if self._A.shape[0] and (np.abs(self._b - self._A @ x) > _ACCEPT_TOL).any():
            return None
        return fun


def _bounds_arrays(bounds) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([-math.inf if b[0] is None else float(b[0]) for b in bounds])
    hi = np.array([math.inf if b[1] is None else float(b[1]) for b in bounds])
    return lo, hi


def _lp_max(c_obj: np.ndarray, A_eq: np.ndarray, b_eq: np.ndarray, bounds) -> float | None:
    """``max c^T z`` subject to ``A_eq z = b_eq`` and bounds, or ``None`` when infeasible."""
    lo, hi = _bounds_arrays(bounds)
    v = _Program(-np.asarray(c_obj, dtype=float), A_eq, b_eq, lo, hi).minimum()
    return None if v is None else float(-v)


class _Programs(threading.local):
    """The deceleration LPs' HiGHS models, per thread (a HiGHS instance is not shared between
    threads) and per process (not carried across a fork)."""

    def __init__(self):
        self.pid = os.getpid()
        self.decel: OrderedDict = OrderedDict()
        self.hulls: OrderedDict = OrderedDict()


_PROGRAMS = _Programs()
_DECEL_MODELS = 64  #: deceleration models kept (one per allocation and health seen lately)


def _store() -> _Programs:
    """This thread's kept models, emptied in a forked child (not carried across a fork)."""
    store = _PROGRAMS
    if store.pid != os.getpid():
        store.decel.clear()
        store.hulls.clear()
        store.pid = os.getpid()
    return store


def _decel_program(M: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> _Program:
    store = _store()
    M = np.asarray(M, dtype=float)
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    key = (M.shape, M.tobytes(), lo.tobytes(), hi.tobytes())
    prog = store.decel.get(key)
    if prog is not None:
        store.decel.move_to_end(key)
        return prog
    n = M.shape[1]
    A = np.zeros((6, n + 1))
    A[:, :n] = M
    c = np.zeros(n + 1)
    c[n] = 1.0
    # max alpha: minimize -alpha, with the costs linprog(-c) passes (its signed zeros too)
    prog = _Program(-c, A, np.zeros(6), np.r_[lo, -math.inf], np.r_[hi, math.inf])
    store.decel[key] = prog
    while len(store.decel) > _DECEL_MODELS:
        store.decel.popitem(last=False)
    return prog


#: [-] a facet whose unit normal has at most this component along the (unit) direction counts as
#: parallel to it (the LP's HiGHS drops matrix entries below 1e-9: a rotated body axis with
#: 1e-12 of another component is that axis there, and so it is here)
_HULL_TANGENT = 1e-9
_HULLS_KEPT = 64  #: zero-torque force sets kept (one per allocation and health seen lately)
#: thrusters (usable) beyond which the vertex enumeration (C(m, 3) 2^(m-3) candidates: 1.1e5 at
#: 12, 4.6e6 at 16) is not done: the LP answers
_HULL_MAX_THRUSTERS = 16


class _ForceHull:
    """The zero-torque force set ``Z = {M_F u : M_tau u = 0, 0 <= u <= hi}`` as its facets
    ``A f <= b`` (unit normals; ``Z`` contains the origin, so ``b >= 0``), for bounds without a
    stuck-on thruster. Then the deceleration LP's optimum along a unit ``d`` is where the ray
    leaves ``Z``: ``min b_k / (a_k . d)`` over the facets with ``a_k . d > 0``, a few
    microseconds against ~0.25 ms for the LP (the monitor solves 10 to 20 a step with a
    thruster off, for its per-axis turn search).

    ``Z`` is the projection of the polytope ``P = {u in box : M_tau u = 0}``, so it is the convex
    hull of the projected vertices of ``P``; a vertex of ``P`` has every coordinate at a bound
    but at most ``rank(M_tau)`` (3): enumerated over the triples of thrusters and the bound
    patterns of the others. :func:`_force_hull` returns None where this does not apply (a
    stuck-on thruster: there the LP is kept, whose "no equilibrium within HiGHS's tolerances" is
    the conservative answer the monitor relies on; fewer than 3 torque directions; a flat ``Z``)
    and the LP answers."""

    __slots__ = ("A", "b")

    def __init__(self, A: np.ndarray, b: np.ndarray):
        self.A, self.b = A, b

    def alpha(self, d: np.ndarray) -> float | None:
        ad = self.A @ d
        out = ad > _HULL_TANGENT
        if not out.any():
            return None
        return float(np.min(self.b[out] / ad[out]))


def _force_hull_of(M: np.ndarray, hi: np.ndarray) -> _ForceHull | None:
    from itertools import combinations

    from scipy.spatial import ConvexHull, QhullError

    free = np.flatnonzero(hi > 0)
    m = free.size
    if m < 4 or m > _HULL_MAX_THRUSTERS:
        return None
    Mt, MF, h = M[3:, free], M[:3, free], hi[free]
    if np.linalg.matrix_rank(Mt) < 3:
        return None
    pts = [np.zeros((1, 3))]
    k = m - 3
    bits = ((np.arange(2 ** k)[:, None] >> np.arange(k)[None, :]) & 1).astype(float)  # (2^k, k)
    for tri in combinations(range(m), 3):
        tri = list(tri)
        B = Mt[:, tri]
        if abs(np.linalg.det(B)) < 1e-12:
            continue
        oth = [i for i in range(m) if i not in tri]
        Uo = bits * h[oth]
        ub = np.linalg.solve(B, -(Mt[:, oth] @ Uo.T)).T  # (2^k, 3)
        tol = 1e-12 * max(1.0, float(h.max()))
        ok = np.all(ub >= -tol, axis=1) & np.all(ub <= h[tri] + tol, axis=1)
        if ok.any():
            u = np.zeros((int(ok.sum()), m))
            u[:, oth] = Uo[ok]
            u[:, tri] = np.clip(ub[ok], 0.0, h[tri])
            pts.append(u @ MF.T)
    P = np.unique(np.vstack(pts), axis=0)
    if len(P) < 4:
        return None
    try:
        hull = ConvexHull(P)
    except (QhullError, ValueError):
        return None  # flat (no push along some direction at all): the LP answers
    eq = hull.equations
    A, b = eq[:, :3].copy(), -eq[:, 3].copy()
    if not np.all(np.isfinite(A)) or not np.all(np.isfinite(b)) or np.any(b < -1e-9):
        return None
    b = np.maximum(b, 0.0)  # the origin is in Z: an offset below 0 is rounding
    A.setflags(write=False)
    b.setflags(write=False)
    return _ForceHull(A, b)


def _force_hull(M: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> _ForceHull | None:
    """The kept :class:`_ForceHull` of these bounds, or None (see there)."""
    if np.any(lo != 0.0):
        return None
    store = _store()
    key = (M.shape, M.tobytes(), hi.tobytes())
    if key in store.hulls:
        store.hulls.move_to_end(key)
        return store.hulls[key]
    hull = _force_hull_of(M, hi)
    store.hulls[key] = hull
    while len(store.hulls) > _HULLS_KEPT:
        store.hulls.popitem(last=False)
    return hull


def _decel_lp(M: np.ndarray, lo, hi, d: np.ndarray) -> float | None:
    """Largest ``alpha`` with ``M_F u = alpha d, M_tau u = 0``; ``None`` if no equilibrium.
    Through the kept zero-torque force set where there is one (:class:`_ForceHull`), else the
    LP (:func:`_decel_lp_highs`)."""
    M = np.asarray(M, dtype=float)
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    hull = _force_hull(M, lo, hi)
    if hull is not None:
        d = np.asarray(d, dtype=float)
        nd = math.sqrt(d.dot(d))
        v = hull.alpha(d / nd)
        if v is not None:
            return v / nd
    return _decel_lp_highs(M, lo, hi, d)


def _decel_lp_highs(M: np.ndarray, lo, hi, d: np.ndarray) -> float | None:
    """:func:`_decel_lp` by the LP itself (scipy's HiGHS, as linprog)."""
    prog = _decel_program(M, lo, hi)
    col = np.zeros(6)
    col[:3] = -np.asarray(d, dtype=float)
    prog.replace_last_column(col)
    v = prog.minimum()
    return None if v is None else float(-v)


def _decel_lp_linprog(M: np.ndarray, lo, hi, d: np.ndarray) -> float | None:
    """:func:`_decel_lp` through ``scipy.optimize.linprog`` (the reference the tests compare with)."""
    n = M.shape[1]
    A = np.zeros((6, n + 1))
    A[:, :n] = M
    A[:3, n] = -d
    c = np.zeros(n + 1)
    c[n] = 1.0
    res = linprog(-c, A_eq=A, b_eq=np.zeros(6), bounds=list(zip(lo, hi)) + [(None, None)], method="highs")
    return None if res.status != 0 else float(-res.fun)


def max_deceleration(vehicle: Vehicle, direction_B, healthy=None, stuck_on=None) -> float:
    """Largest acceleration [m/s^2] along the body direction ``direction_B`` with zero torque
    (stuck-on force and torque cancelled); 0 when none (or when stuck-on thrust cannot be
    cancelled at all).

    Raises:
        ValueError: ``direction_B`` is not a finite non-zero 3-vector, or a mask is malformed.
    """
    d = _unit(direction_B, "direction_B")
    lo, hi = thrust_bounds(vehicle, healthy, stuck_on)
    a = _decel_lp(vehicle.allocation, lo, hi, d)
    return 0.0 if a is None or a < _EPS_FORCE else a / vehicle.mass


@lru_cache(maxsize=256)
def _cap_bounds(key: "_VehicleKey", healthy: tuple, stuck_on: tuple) -> tuple[np.ndarray, np.ndarray]:
    """:func:`thrust_bounds` of checked mask tuples (a :class:`Capability`'s), kept."""
    lo, hi = thrust_bounds(key.vehicle, np.array(healthy, dtype=bool), np.array(stuck_on, dtype=bool))
    lo.setflags(write=False)
    hi.setflags(write=False)
    return lo, hi


def _cap_deceleration(vehicle: Vehicle, cap: "Capability", direction_B: np.ndarray) -> float:
    """:func:`max_deceleration` with ``cap``'s masks, for a direction computed here (finite,
    non-zero): the same normalization and LP without re-checking the inputs."""
    a = np.asarray(direction_B, dtype=float)
    d = a / _norm(a)
    lo, hi = _cap_bounds(_VehicleKey(vehicle), cap.healthy, cap.stuck_on)
    v = _decel_lp(vehicle.allocation, lo, hi, d)
    return 0.0 if v is None or v < _EPS_FORCE else v / vehicle.mass


def _norm(a: np.ndarray) -> float:
    """``float(np.linalg.norm(a))`` of a 1-D float array, without its dispatch: numpy computes
    exactly ``sqrt(a.dot(a))`` there (the same bits)."""
    return math.sqrt(a.dot(a))


def _unit(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected a finite 3-vector, got {np.asarray(v).tolist()}")
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise ValueError(f"{name}: must be non-zero")
    return a / n


def _table_directions() -> np.ndarray:
    """Body directions of the turn-first table: the 26 cube directions and a Fibonacci sphere."""
    g = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)], float)
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    m = 48
    k = np.arange(m) + 0.5
    z = 1.0 - 2.0 * k / m
    phi = math.pi * (1.0 + math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    fib = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return np.vstack([g, fib])


_DIRS = _table_directions()
_AXES = np.vstack([np.eye(3), -np.eye(3)])


@dataclass(frozen=True)
class Capability:
    """What a vehicle with a given thruster health can still do (independent of its state).

    Attributes:
        healthy, stuck_on: the masks it was computed for.
        equilibrium: the stuck-on wrench can be cancelled (otherwise nothing else holds).
        directions: ``(K, 3)`` unit body directions of the table.
        accel: ``(K,)`` zero-torque acceleration along each [m/s^2] (LP values).
        torque_axes: principal body axes about which torque of both signs is available (force
            allowed), e.g. ``(0, 1, 2)``: what physics allows for turning (:func:`can_stop`).
        clean_torque_axes: the same with zero net force: turns that leave the velocity alone.
        alpha: angular acceleration [rad/s^2] assumed for a clean rest-to-rest turn about any
            axis; 0 unless all three axes are clean. Conservative: the zero-force torque polytope
            contains the octahedron of its six principal support points, whose radius along any
            axis is at least ``min_i tau_i / sqrt(3)``; divided by the largest principal inertia.
        force_support: ``(6,)`` largest zero-torque force along ``+x, +y, +z, -x, -y, -z`` [N].
        clean_torque: ``(6,)`` largest zero-force torque about ``+x, .., -z`` [N m].
        torque_support: ``(6,)`` largest torque about ``+x, .., -z`` with forces allowed [N m]
            (what a turn with coupled thrusters has; :func:`stop_distance_allowing_turns`).
        j_max: the largest principal inertia [kg m^2].
    """

    healthy: tuple[bool, ...]
    stuck_on: tuple[bool, ...]
    equilibrium: bool
    directions: np.ndarray
    accel: np.ndarray
    torque_axes: tuple[int, ...]
    clean_torque_axes: tuple[int, ...]
    alpha: float
    force_support: np.ndarray
    clean_torque: np.ndarray
    torque_support: np.ndarray = field(default_factory=lambda: np.zeros(6))
    j_max: float = 1.0  #: largest principal inertia [kg m^2]

    @property
    def coupled_alpha(self) -> float:
        """Angular acceleration [rad/s^2] assumed for a rest-to-rest turn about any axis when
        forces may come with the torque: ``min_i torque_support_i / (sqrt 3 J_max)`` when torque
        of both signs exists about all three axes (the octahedron bound of :attr:`alpha`, on the
        torque polytope with forces allowed), else 0."""
        if len(self.torque_axes) < 3:
            return 0.0
        return float(np.min(self.torque_support) / math.sqrt(3.0) / self.j_max)

    @property
    def best(self) -> tuple[np.ndarray, float]:
        """The table direction with the largest zero-torque acceleration, and that value."""
        k = int(np.argmax(self.accel))
        return self.directions[k], float(self.accel[k])

    @property
    def can_push(self) -> bool:
        """Some non-zero force is available at zero torque (in some body direction)."""
        return bool(self.equilibrium and np.max(self.force_support) > _EPS_FORCE)


def capability(vehicle: Vehicle, healthy=None, stuck_on=None) -> Capability:
    """The :class:`Capability` of ``vehicle`` with these masks (cached: ~80 LPs the first time)."""
    h, s = health_masks(vehicle, healthy, stuck_on)
    return _capability(_VehicleKey(vehicle), tuple(bool(b) for b in h), tuple(bool(b) for b in s))


class _VehicleKey:
    """Hashable by identity wrapper (Vehicle holds arrays and is not hashable by value)."""

    __slots__ = ("vehicle",)

    def __init__(self, vehicle):
        self.vehicle = vehicle

    def __hash__(self):
        return id(self.vehicle)

    def __eq__(self, other):
        return isinstance(other, _VehicleKey) and other.vehicle is self.vehicle


@lru_cache(maxsize=256)
def _capability(key: _VehicleKey, healthy: tuple, stuck_on: tuple) -> Capability:
    vehicle = key.vehicle
    M = vehicle.allocation
    n = M.shape[1]
    lo, hi = thrust_bounds(vehicle, np.array(healthy), np.array(stuck_on))
    bounds = list(zip(lo, hi))
    eq = _lp_max(np.zeros(n), M, np.zeros(6), bounds) is not None
    dirs = _DIRS
    if eq:
        acc = np.array([_decel_lp(M, lo, hi, d) or 0.0 for d in dirs]) / vehicle.mass
        acc[acc < _EPS_FORCE / vehicle.mass] = 0.0
        # support of the zero-torque force set along the six principal directions
        fsup = np.array([max(_lp_max(e @ M[:3], M[3:], np.zeros(3), bounds) or 0.0, 0.0) for e in _AXES])
        # support of the torque set along the six principal directions, forces allowed, and
        # with zero net force (a "clean" turn that leaves the velocity alone); the sets contain
        # the origin (an equilibrium exists), so the supports are >= 0
        tsup = np.array([_lp_max(e @ M[3:], None, None, bounds) for e in _AXES], dtype=float)
        csup = np.array([max(_lp_max(e @ M[3:], M[:3], np.zeros(3), bounds) or 0.0, 0.0) for e in _AXES])
        axes = tuple(i for i in range(3) if tsup[i] > _EPS_FORCE and tsup[i + 3] > _EPS_FORCE)
        clean = tuple(i for i in range(3) if csup[i] > _EPS_FORCE and csup[i + 3] > _EPS_FORCE)
        J = np.asarray(vehicle.inertia)
        alpha = float(np.min(csup) / math.sqrt(3.0) / np.max(np.linalg.eigvalsh(J))) if len(clean) == 3 else 0.0
    else:
        acc = np.zeros(len(dirs))
        fsup = np.zeros(6)
        csup = np.zeros(6)
        tsup = np.zeros(6)
        axes, clean, alpha = (), (), 0.0
    tsup = np.maximum(np.nan_to_num(np.asarray(tsup, dtype=float), nan=0.0), 0.0)
    for a in (acc, fsup, csup, tsup):
        a.setflags(write=False)
    j_max = float(np.max(np.linalg.eigvalsh(np.asarray(vehicle.inertia))))
    return Capability(healthy, stuck_on, eq, dirs, acc, axes, clean, alpha, fsup, csup, tsup, j_max)


# ---- braking -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Braking:
    """How the vehicle would stop from its current state.

    Attributes:
        speed: |v| [m/s].
        direction: unit velocity direction in S (zeros at rest).
        strategy: ``"at_rest"``, ``"straight"`` (brake in the current attitude), ``"turn_first"``,
            ``"coupled_turn"`` (a turn with coupled thrusters about any axis first),
            ``"axis_pair_turn"`` (two turns with coupled thrusters about two principal axes
            first, when only two axes have torque of both signs) or ``"none"`` (no deceleration
            available: it cannot stop).
        decel: deceleration used [m/s^2] (after ``REACH_DECEL_FACTOR``).
        brake_distance: ``|v|^2 / (2 decel)`` [m].
        latency_distance: ``|v| t_lat`` [m].
        turn_angle: rotation before braking [rad]; turn_time [s]; turn_distance = ``|v| turn_time``.
        distance: total stopping distance [m] (``inf`` when it cannot stop).
        body_direction: the body direction that will push against the velocity.
        turn_axis: unit body axis of the turn (zeros without one): the new attitude is
            ``q * Exp(turn_angle * turn_axis)``, which brings ``body_direction`` onto the
            direction the current attitude has for ``-v``.
        turn_alpha: the angular acceleration [rad/s^2] the turn time assumes (0 without a turn).
        turn_axis2, turn_angle2, turn_alpha2: the second leg of an ``"axis_pair_turn"`` (zeros
            otherwise): after the first leg the attitude is turned on by ``Exp(turn_angle2 *
            turn_axis2)`` (a body axis again), so that the new attitude is ``q * Exp(turn_angle *
            turn_axis) * Exp(turn_angle2 * turn_axis2)``; ``turn_time`` covers both legs.
    """

    speed: float
    direction: np.ndarray
    strategy: str
    decel: float
    brake_distance: float
    latency_distance: float
    turn_angle: float
    turn_time: float
    turn_distance: float
    distance: float
    body_direction: np.ndarray
    turn_axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    turn_alpha: float = 0.0
    turn_axis2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    turn_angle2: float = 0.0
    turn_alpha2: float = 0.0

    def path(self, r, *, horizon: float = margins.UNSTOPPABLE_HORIZON_S) -> np.ndarray:
        """Centre positions ``(2, 3)`` of the straight braking path from ``r`` (S) [m]; when it
        cannot stop, the coasting path over ``horizon`` seconds."""
        r = np.asarray(r, dtype=float)
        length = self.distance if math.isfinite(self.distance) else self.speed * horizon
        return np.stack([r, r + self.direction * length])


def shortest_arm(vehicle: Vehicle, healthy) -> float | None:
    """[m] The shortest moment arm ``|p x d|`` among the thrusters ``healthy`` marks (arms of
    1e-6 m or less, pure forces, left out); ``None`` when there is none."""
    arms = [float(np.linalg.norm(np.cross(t.position, t.direction))) for t, ok in zip(vehicle.thrusters, healthy) if ok]
    arms = [a for a in arms if a > 1e-6]
    return min(arms) if arms else None


def turn_time(angle, w, alpha, rate_max: float = margins.FALLBACK_MAX_RATE_RADPS):
    """Time [s] of a rest-to-rest turn by ``angle`` [rad] at angular acceleration ``alpha``
    [rad/s^2] with the rate capped at ``rate_max``, after first stopping a rate ``w`` [rad/s]:
    ``w / alpha`` plus ``2 sqrt(angle / alpha)`` (bang-bang) or, when that would exceed the cap,
    ``angle / rate_max + rate_max / alpha``. Array arguments broadcast."""
    angle = np.asarray(angle, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    bang = 2.0 * np.sqrt(angle / alpha)
    capped = angle / rate_max + rate_max / alpha
    t = w / alpha + np.where(angle * alpha > rate_max * rate_max, capped, bang)
    return float(t) if t.ndim == 0 else t


def braking(vehicle: Vehicle, x, latency: float, healthy=None, stuck_on=None, *,
            decel_factor: float = margins.REACH_DECEL_FACTOR, allow_turn: bool = True,
            axis_turns: bool = False, coupled_turns: bool = False, pair_turns: bool = False,
            rate_limit: float | None = None) -> Braking:
    """The shortest of the straight and turn-first stops from state ``x`` (see module notes).

    Args:
        x: 13-state ``[r, q, v, w]`` (v in S, w in B).
        latency: time before braking starts [s] (one control period, plus any extra).
        decel_factor: fraction of the LP deceleration assumed achievable.
        allow_turn: consider turning first to a table direction (only when clean torque of both
            signs exists about all three axes: ``Capability.alpha > 0``; ~1 LP per call).
        axis_turns: when not all axes are clean and braking straight is weak (< half the best),
            also search turns about each clean principal axis (24 LPs per axis; for the
            fallback's one-time plan, not for every monitor step).
        coupled_turns: when nothing above stops the vehicle, allow the ``"coupled_turn"`` of
            :func:`stop_models` (a turn by pi with coupled thrusters at
            :attr:`Capability.coupled_alpha`, then braking along the best direction): the model a
            recovery certification used for its degraded speed limit (the monitor judges a
            resumed flight with it). ``rate_limit``: the body rate [rad/s] such a turn first
            stops (default the current rate).
        pair_turns: with ``coupled_turns``, and torque of both signs about two principal axes
            only (``coupled_alpha`` 0), the ``"axis_pair_turn"`` of :func:`axis_pair_turn`
            instead: two such axes still reach every attitude (:func:`can_stop`). For the
            fallback's plan after a stalled brake, not for the monitor's verdicts: that stop is
            slow (legs of up to pi at ``FALLBACK_PAIR_MAX_RATE_RADPS``) and the fallback tries
            it only after its brake stalled, so the monitor keeps calling such a state
            ``no_stop`` and hands over at once (campaign seed 2027, row 236: judged by the pair
            model, it flew on 10 s longer and left the tube by 3.5 m).

    Raises:
        ValueError: non-finite state, or ``latency < 0``, or ``decel_factor`` not in (0, 1].
    """
    x = np.asarray(x, dtype=float)
    if x.shape != (13,) or not np.all(np.isfinite(x)):
        raise ValueError("x: expected a finite 13-state [r, q, v, w]")
    if not (latency >= 0 and math.isfinite(latency)):
        raise ValueError(f"latency: must be finite and >= 0 [s], got {latency}")
    if not (0 < decel_factor <= 1):
        raise ValueError(f"decel_factor: must be in (0, 1], got {decel_factor}")
    v = x[7:10]
    speed = _norm(v)
    zero = np.zeros(3)
    if speed < margins.REST_SPEED_MPS:
        return Braking(speed, zero, "at_rest", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, zero)
    vhat = v / speed
    R = quat_to_rot(x[3:7] / _norm(x[3:7]))
    d_B = -(R.T @ vhat)  # the body direction that has to push
    lat = speed * latency
    w = _norm(x[10:13])
    cap = capability(vehicle, healthy, stuck_on)

    def option(strategy, a, angle, t_turn, D, axis, alpha=0.0):
        bd = float(speed * speed / (2 * a))
        return Braking(speed, vhat, strategy, float(a), bd, lat, float(angle), float(t_turn),
                       float(speed * t_turn), float(lat + speed * t_turn + bd), np.array(D, float), np.array(axis, float),
                       float(alpha))

    a0 = _cap_deceleration(vehicle, cap, d_B) * decel_factor
    best = option("straight", a0, 0.0, 0.0, d_B, zero) if a0 > 0 else None
    if allow_turn and cap.alpha > 0:
        ang = np.arccos(np.minimum(np.maximum(cap.directions @ d_B, -1.0), 1.0))  # clip, cheaper
        t_turn = turn_time(ang, w, cap.alpha)
        acc = cap.accel * decel_factor
        total = lat + speed * t_turn + speed * speed / (2 * np.where(acc > 0, acc, np.nan))
        total = np.where(acc > 0, total, np.inf)
        k = int(np.argmin(total))
        if math.isfinite(total[k]) and (best is None or total[k] < best.distance):
            D = cap.directions[k]
            axis = np.cross(D, d_B)
            axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-12 else _any_normal(D)
            best = option("turn_first", acc[k], ang[k], t_turn[k], D, axis, cap.alpha)
    if axis_turns and cap.alpha == 0 and cap.clean_torque_axes and (a0 < 0.5 * cap.best[1] * decel_factor):
        best = _axis_turn_search(vehicle, cap, d_B, w, speed, lat, decel_factor, best, option)
    if best is None and coupled_turns and cap.coupled_alpha > 0 and cap.best[1] > 0:
        t_turn = turn_time(math.pi, w if rate_limit is None else max(w, float(rate_limit)), cap.coupled_alpha)
        D = cap.best[0]
        axis = np.cross(D, d_B)
        axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-12 else _any_normal(D)
        return option("coupled_turn", cap.best[1] * decel_factor, math.pi, t_turn, D, axis, cap.coupled_alpha)
    if best is None and coupled_turns and pair_turns and cap.coupled_alpha == 0 and len(cap.torque_axes) == 2 \
            and cap.best[1] > 0:
        w0 = w if rate_limit is None else max(w, float(rate_limit))
        pair = axis_pair_turn(cap, d_B, w0, decel_factor, speed, lat,
                              byproduct=torque_byproduct(vehicle, healthy), inertia=np.diag(np.asarray(vehicle.inertia)),
                              mass=float(vehicle.mass))
        if pair is not None:
            return pair._replace_speed(speed, vhat)
    if best is None:
        return Braking(speed, vhat, "none", 0.0, math.inf, lat, 0.0, 0.0, 0.0, math.inf, d_B, zero)
    return best


def _axis_turn_search(vehicle: Vehicle, cap: "Capability", d_B, w: float, speed: float, lat: float,
                      decel_factor: float, best, option):
    """:func:`braking`'s per-axis turn search: turns by -165 .. 180 degrees in 15 degree steps
    about each clean principal axis, then braking along the turned direction; the shortest stop
    of these and ``best`` (the straight or table-turn stop, or None), as the sequential search
    "the first candidate strictly shorter than the best so far" would pick it.

    Each candidate's deceleration is an LP (24 per axis, ~0.2 ms each: in a faulted flight this
    search was 85 % of the monitor's check). A candidate's stop is at least ``lat + speed t_turn +
    speed^2 / (2 a_ub)`` with ``a_ub`` an upper bound of its LP (the thrust bounds' largest force
    along the direction, the equality and bound tolerances HiGHS's answer is accepted within
    added), which needs no LP; candidates are solved in order of that bound, and the search stops
    at the first whose bound exceeds the shortest stop found (none after it can be shorter). The
    winner is then the first, in the sequential order, of the shortest: the same answer to the
    bit as solving every LP in turn (tests/test_monitor_speed_equivalence.py)."""
    J_max = float(np.max(np.linalg.eigvalsh(np.asarray(vehicle.inertia))))
    lo, hi = _cap_bounds(_VehicleKey(vehicle), cap.healthy, cap.stuck_on)
    F = np.asarray(vehicle.allocation, dtype=float)[:3]
    slack = (F.shape[1] + 2) * _ACCEPT_TOL * 1.01  # what an accepted LP answer may exceed the bound by [N]
    scale = decel_factor / vehicle.mass * (1.0 + 1e-9)
    cands = []  # (bound on the stop distance, sequential order, e, phi, D, t_turn, alpha_e)
    phis = _AXIS_TURN_ANGLES
    for i in cap.clean_torque_axes:
        e = np.eye(3)[i]
        if np.linalg.norm(np.cross(e, d_B)) < 1e-9:
            continue  # a rotation about e does not move d_B
        alpha_e = min(cap.clean_torque[i], cap.clean_torque[i + 3]) / J_max
        Ds = _rotate_all(d_B, e, -phis)  # rotating D by phi about e gives d_B (each row _rotate's bits)
        t_turns = turn_time(np.abs(phis), w, alpha_e)
        P = (Ds / np.sqrt(np.einsum("ij,ij->i", Ds, Ds))[:, None]) @ F  # each thruster's force along D per newton
        ubs = (np.sum(np.maximum(lo * P, hi * P), axis=1) + slack) * scale
        for k, phi in enumerate(phis):
            ub, t_turn = float(ubs[k]), float(t_turns[k])
            bound = lat + speed * t_turn + speed * speed / (2.0 * ub) if ub > 0 else math.inf
            cands.append((bound, len(cands), e, float(phi), Ds[k], t_turn, alpha_e))
    found = []  # (sequential order, candidate)
    shortest = best.distance if best is not None else math.inf
    for bound, order, e, phi, D, t_turn, alpha_e in sorted(cands, key=lambda c: (c[0], c[1])):
        if bound > shortest:
            break
        a = _cap_deceleration(vehicle, cap, D) * decel_factor
        if a <= 0:
            continue
        cand = option("turn_first", a, abs(phi), t_turn, D, e * math.copysign(1.0, phi), alpha_e)
        found.append((order, cand))
        shortest = min(shortest, cand.distance)
    for _, cand in sorted(found, key=lambda oc: oc[0]):
        if best is None or cand.distance < best.distance:
            best = cand
    return best


@dataclass(frozen=True)
class _PairPlan:
    decel: float
    t_turn: float
    D: np.ndarray
    legs: tuple  # ((axis, angle, alpha), (axis, angle, alpha))
    lat: float
    dv: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the turns' pushes (start body frame)
    miss: float = 0.0  # [rad] angle between the push and the velocity after the turns

    def _replace_speed(self, speed: float, vhat: np.ndarray) -> Braking:
        (e1, a1, al1), (e2, a2, al2) = self.legs
        bd = float(speed * speed / (2 * self.decel))
        return Braking(speed, vhat, "axis_pair_turn", float(self.decel), bd, self.lat, float(a1), float(self.t_turn),
                       float(speed * self.t_turn), float(self.lat + speed * self.t_turn + bd), np.array(self.D, float),
                       np.array(e1, float), float(al1), np.array(e2, float), float(a2), float(al2))


def axis_alpha(cap: Capability, i: int) -> float:
    """Angular acceleration [rad/s^2] assumed for a rest-to-rest turn about principal body axis
    ``i`` with coupled thrusters: the smaller of the two torque supports about it (forces
    allowed) over the largest principal inertia; 0 without torque of both signs about it."""
    if i not in cap.torque_axes:
        return 0.0
    return float(min(cap.torque_support[i], cap.torque_support[i + 3]) / cap.j_max)


def torque_byproduct(vehicle: Vehicle, healthy) -> np.ndarray:
    """``(6, 3)`` The body force [N] that comes with each newton-metre of torque about ``+x, +y,
    +z, -x, -y, -z`` when the ``healthy`` thrusters give it with the least force (a small torque,
    fitted as the fallback allocates a turn: torque first, then the least force, then the least
    thrust; non-negative least squares). Zero for an axis with clean torque of that sign; for a
    coupled one (thruster 10 or 11 alone for torque about x with 4, 7, 8, 9 off) the push its
    turns cannot avoid. Rows without any torque of that sign are NaN. Cached per health."""
    h, _ = health_masks(vehicle, healthy, None)
    return _torque_byproduct(_VehicleKey(vehicle), tuple(bool(b) for b in h))


_BYPRODUCT_TORQUE_NM = 0.01  # [N m] the small torque whose cheapest force torque_byproduct fits
# The fallback's allocation weights (safety.fallback imports them, so that torque_byproduct fits a
# torque exactly as StopAndHold.allocate gives a turn's):
_PRIORITY = 100.0  # weight ratio of the prioritised wrench part in the allocation
_REG = 1e-4  # regularization weight toward low thrust (relative to unit-weight wrench rows)
_F_SCALE = 1.0  # [N] normalizer of force rows
_TAU_SCALE = 0.12  # [N m] normalizer of torque rows


@lru_cache(maxsize=256)
def _torque_byproduct(key: "_VehicleKey", healthy: tuple) -> np.ndarray:
    M = np.asarray(key.vehicle.allocation, dtype=float)
    cols = np.flatnonzero(np.array(healthy))
    out = np.full((6, 3), np.nan)
    if cols.size:
        # torque first, as the fallback allocates a turn, and a small pull toward low thrust
        D = np.array([1.0 / _F_SCALE] * 3 + [_PRIORITY / _TAU_SCALE] * 3)
        A = np.vstack([D[:, None] * M[:, cols], math.sqrt(_REG) * np.eye(cols.size)])
        for k, e in enumerate(_AXES):
            tau = _BYPRODUCT_TORQUE_NM * e
            b = np.concatenate([D * np.r_[np.zeros(3), tau], np.zeros(cols.size)])
            u, _ = nnls(A, b)
            got = M[3:, cols] @ u
            if float(got @ e) > 0.9 * _BYPRODUCT_TORQUE_NM:
                out[k] = (M[:3, cols] @ u) / _BYPRODUCT_TORQUE_NM
    out.setflags(write=False)
    return out


def axis_pair_turn(cap: Capability, d_B, w: float, decel_factor: float, speed: float, lat: float, *,
                   byproduct: np.ndarray | None = None, inertia=None, mass: float | None = None):
    """The stop by two turns about the two principal body axes with torque of both signs
    (``cap.torque_axes``, exactly two; coupled thrusters allowed), then braking along a table
    direction ``D`` with zero-torque deceleration. Two perpendicular axes ``e`` (first) and ``u``
    (second) bring ``D`` onto ``d_B`` when ``Rot(e, t1) Rot(u, t2) D = d_B``: ``t2`` solves
    ``(Rot(u, t2) D) . e = d_B . e`` (two roots, when ``|d_B . e|`` is within the circle ``D``
    sweeps about ``u``), ``t1`` is then the angle about ``e`` between the projections. Every
    table direction, both orders and both roots are tried; the shortest stop (latency, both
    rest-to-rest turns at :func:`axis_alpha` and ``FALLBACK_PAIR_MAX_RATE_RADPS``, coasting at the
    current speed, the first also stopping the rate ``w``, then ``speed^2 / (2 decel)``) is
    returned as a ``_PairPlan`` (see :func:`braking`), or ``None`` when no direction can be
    brought onto ``d_B``.

    Without ``byproduct`` the translation the coupled forces give during the turns is not in
    the model. With ``byproduct`` (:func:`torque_byproduct`), ``inertia`` (principal, ``(3,)``)
    and ``mass`` it is: each leg's spin-up and spin-down (``J_i`` times its peak rate,
    ``min(rate cap, sqrt(alpha |t|))``, of torque impulse) push the body by ``byproduct`` per
    N m s, at the attitude the leg starts and ends at (:func:`pair_turn_pushes`). The plans are
    then ranked from the speed after the turns (coasting at the mean of the two speeds while
    turning), and the aim is moved to where the velocity will be when the turns end: the plan
    for ``-v_after`` replaces the one for ``d_B`` while that brings the push closer to the
    velocity it will meet (``PAIR_AIM_ITERATIONS`` at most). Campaign seed 2027, row 236 (4, 7,
    8, 9 off): thrusters 10 and 11 turn about x and both push along body -z; a plan that ignored
    it turned about x first with -z along the velocity (0.26 -> 0.35 m/s), and one that aimed at
    the velocity before the turn left the push across the velocity after it (0.03 m/s along body
    y that nothing without torque pushes against)."""
    if len(cap.torque_axes) != 2:
        return None
    d_B = np.asarray(d_B, dtype=float)
    if byproduct is None:
        return _pair_search(cap, d_B, w, decel_factor, speed, lat, None)
    model = (np.nan_to_num(np.asarray(byproduct, dtype=float), nan=0.0), np.asarray(inertia, dtype=float), float(mass))
    v0 = -d_B * speed
    plan = _pair_search(cap, d_B, w, decel_factor, speed, lat, model, v0)
    if plan is None:
        return None
    for _ in range(PAIR_AIM_ITERATIONS):
        if plan.miss < 1e-3:
            break
        va = v0 + plan.dv
        n = _norm(va)
        if not n > 1e-9:
            break
        cand = _pair_search(cap, -va / n, w, decel_factor, speed, lat, model, v0)
        if cand is None or cand.miss >= plan.miss:
            break
        plan = cand
    return plan


PAIR_AIM_ITERATIONS = 6  #: re-aims of an axis-pair plan at the velocity its turns leave (see axis_pair_turn)


def _pair_search(cap: Capability, d_B: np.ndarray, w: float, decel_factor: float, speed: float, lat: float, model,
                 v0: np.ndarray | None = None):
    """The best axis-pair plan bringing a table direction onto ``d_B`` (:func:`axis_pair_turn`);
    with ``model`` ``(byproduct, inertia, mass)`` ranked from the speed after the turns starting
    from body velocity ``v0``, and ``miss`` the angle [rad] between the push and the velocity
    after the turns (0 without a model)."""
    ok = cap.accel > 0
    if not ok.any():
        return None
    Ds = cap.directions[ok]
    acc = cap.accel[ok] * decel_factor
    best = None
    for first, second in (cap.torque_axes, cap.torque_axes[::-1]):
        e, u = np.eye(3)[first], np.eye(3)[second]
        al_e, al_u = axis_alpha(cap, first), axis_alpha(cap, second)
        if not (al_e > 0 and al_u > 0):
            continue
        A = Ds @ e
        B = np.cross(u, Ds) @ e
        c = float(d_B @ e)
        Rn = np.hypot(A, B)
        feasible = Rn >= abs(c) - 1e-12
        if not feasible.any():
            continue
        base = np.arctan2(B, A)
        delta = np.arccos(np.clip(c / np.where(Rn > 1e-12, Rn, 1.0), -1.0, 1.0))
        for sgn in (1.0, -1.0):
            t2 = _wrap(base + sgn * delta)
            D2 = _rotate_rows(u, t2, Ds)
            p = D2 - np.outer(D2 @ e, e)
            s_ = d_B - e * c
            t1 = np.arctan2(np.cross(p, s_) @ e, p @ s_)
            rmax = margins.FALLBACK_PAIR_MAX_RATE_RADPS
            tt = turn_time(np.abs(t1), w, al_e, rmax) + turn_time(np.abs(t2), 0.0, al_u, rmax)
            if model is None:
                dv = np.zeros((len(Ds), 3))
                total = np.where(feasible, lat + speed * tt + speed * speed / (2 * acc), np.inf)
                miss = np.zeros(len(Ds))
            else:
                dv = pair_turn_pushes(first, t1, al_e, second, t2, al_u, *model)
                va = v0[None, :] + dv
                s_a = np.linalg.norm(va, axis=1)
                total = np.where(feasible, lat + 0.5 * (speed + s_a) * tt + s_a * s_a / (2 * acc), np.inf)
                # the push ends on d_B (start frame): its angle to the velocity it meets
                miss = np.arccos(np.clip(-(va @ d_B) / np.maximum(s_a, 1e-12), -1.0, 1.0))
            k = int(np.argmin(total))
            if math.isfinite(total[k]) and (best is None or total[k] < best[0]):
                best = (float(total[k]), _PairPlan(float(acc[k]), float(tt[k]), Ds[k].copy(),
                                                   ((e, float(t1[k]), al_e), (u, float(t2[k]), al_u)), float(lat),
                                                   dv[k].copy(), float(miss[k])))
    return None if best is None else best[1]


def pair_turn_pushes(i1: int, t1, al1: float, i2: int, t2, al2: float, byproduct: np.ndarray, inertia: np.ndarray,
                     mass: float) -> np.ndarray:
    """``(K, 3)`` Velocity changes [m/s], in the body frame the turns start in, that axis-pair
    turns by ``t1`` (``(K,)``) about body axis ``i1`` then ``t2`` about ``i2`` give when each
    leg's spin-up and spin-down push ``byproduct`` (:func:`torque_byproduct`, NaN rows as zero)
    per N m s of torque impulse, ``inertia[i]`` times the leg's peak rate
    ``min(FALLBACK_PAIR_MAX_RATE_RADPS, sqrt(alpha |t|))``: the spin-up at the attitude the leg
    starts at, the spin-down at the one it ends at."""
    rmax = margins.FALLBACK_PAIR_MAX_RATE_RADPS
    g = np.nan_to_num(np.asarray(byproduct, dtype=float), nan=0.0)
    t1, t2 = np.atleast_1d(np.asarray(t1, dtype=float)), np.atleast_1d(np.asarray(t2, dtype=float))
    e1, e2 = np.eye(3)[i1], np.eye(3)[i2]

    def push(i, t, al):
        h = inertia[i] * np.minimum(rmax, np.sqrt(al * np.abs(t))) / mass  # [m/s per N]
        up = np.where((t >= 0)[:, None], g[i], g[i + 3])
        down = np.where((t >= 0)[:, None], g[i + 3], g[i])
        return up * h[:, None], down * h[:, None]

    u1, d1 = push(i1, t1, al1)
    u2, d2 = push(i2, t2, al2)
    return u1 + _rotate_rows(e1, t1, d1 + u2 + _rotate_rows(e2, t2, d2))


def _rotate_rows(e: np.ndarray, t: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Rows of ``V`` rotated about the unit axis ``e`` by the angles ``t`` (Rodrigues, per row)."""
    c, s = np.cos(t)[:, None], np.sin(t)[:, None]
    return V * c + np.cross(e, V) * s + np.outer(V @ e, e) * (1 - c)


def _wrap(a):
    """Angles wrapped to ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2 * np.pi)


#: the per-axis turn search's angles [rad]: -165 .. 180 degrees in 15 degree steps
_AXIS_TURN_ANGLES = np.deg2rad(np.arange(-165.0, 181.0, 15.0))
_AXIS_TURN_ANGLES.setflags(write=False)


def _rotate_all(v: np.ndarray, e: np.ndarray, phis: np.ndarray) -> np.ndarray:
    """``(len(phis), 3)``: :func:`_rotate` of ``v`` about ``e`` by each angle, row for row the
    same bits (the same operations in the same order; the cosines and sines from ``math``)."""
    c = np.array([math.cos(p) for p in phis])[:, None]
    s = np.array([math.sin(p) for p in phis])[:, None]
    return v * c + np.cross(e, v) * s + (e * float(e @ v)) * (1 - c)


def _rotate(v: np.ndarray, e: np.ndarray, phi: float) -> np.ndarray:
    """``v`` rotated by ``phi`` about the unit axis ``e`` (Rodrigues)."""
    c, s = math.cos(phi), math.sin(phi)
    return v * c + np.cross(e, v) * s + e * float(e @ v) * (1 - c)


def _any_normal(d: np.ndarray) -> np.ndarray:
    n = np.cross(d, [1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.cross(d, [0.0, 1.0, 0.0])
    return n / np.linalg.norm(n)


# ---- can it stop at all? --------------------------------------------------------------------------

def can_stop(vehicle: Vehicle, healthy_mask, stuck_on_mask, v_body) -> bool:
    """Whether physics still allows the vehicle to stop from body-frame velocity ``v_body``.

    True when the healthy thrusters can cancel the stuck-on force and torque (an equilibrium
    exists) and produce a net force against the velocity with zero torque, either in the current
    attitude or after a turn. Turning is possible about a principal axis when torque of both
    signs is available about it (forces allowed: rest-to-rest turns use opposite couples whose
    impulses cancel); two such axes reach every attitude, one reaches the attitudes about that
    axis only (the body direction must keep its angle to the axis), none only the current one.
    Tumbling strategies (thrusting while spinning) are not considered, so ``False`` means: not
    with a turn-then-brake manoeuvre.

    Raises:
        ValueError: malformed masks or a non-finite ``v_body``.
    """
    v = np.asarray(v_body, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"v_body: expected a finite 3-vector, got {np.asarray(v_body).tolist()}")
    cap = capability(vehicle, healthy_mask, stuck_on_mask)
    if not cap.equilibrium:
        return False
    speed = float(np.linalg.norm(v))
    if speed < margins.REST_SPEED_MPS:
        return True
    d = -v / speed
    if _cap_deceleration(vehicle, cap, d) > 0:
        return True
    if len(cap.torque_axes) >= 2:
        return cap.can_push
    if len(cap.torque_axes) == 1:
        e = np.eye(3)[cap.torque_axes[0]]
        c = float(d @ e)
        # the directions a rotation about e can bring onto d: the circle at angle acos(c) from e
        t1 = np.cross(e, d)
        if np.linalg.norm(t1) < 1e-9:  # d along the axis: rotations about it do not move it
            return False
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(e, t1)
        s = math.sqrt(max(0.0, 1.0 - c * c))
        for phi in np.linspace(0.0, 2 * math.pi, 181)[:-1]:
            dd = c * e + s * (math.cos(phi) * t1 + math.sin(phi) * t2)
            if _cap_deceleration(vehicle, cap, dd) > 0:
                return True
        return False
    return False


# ---- what a degraded vehicle may still be asked to do (recovery's certification) ---------------

@dataclass(frozen=True)
class StopModel:
    """Stopping distance ``s(v) = v (latency + turn_time) + v^2 / (2 decel)`` of one body
    direction of motion, independent of the speed ``v`` (see :func:`stop_models`).

    Attributes:
        direction: unit body direction of the velocity.
        strategy: ``"straight"``, ``"turn_first"`` (as :func:`braking`) or ``"coupled_turn"``
            (turn with coupled thrusters first, see :func:`stop_models`).
        turn_time: [s] the turn before braking (0 straight).
        decel: [m/s^2] the deceleration after it (``REACH_DECEL_FACTOR`` applied).
    """

    direction: np.ndarray
    strategy: str
    turn_time: float
    decel: float

    def distance(self, speed: float, latency: float) -> float:
        return float(speed * (latency + self.turn_time) + speed * speed / (2.0 * self.decel))

    def speed_for(self, distance: float, latency: float) -> float:
        """The largest speed whose stop fits within ``distance`` [m]."""
        c = latency + self.turn_time
        a = self.decel
        return float(max(a * (-c + math.sqrt(c * c + 2.0 * distance / a)), 0.0))


def stop_models(vehicle: Vehicle, healthy=None, stuck_on=None, *, rate: float = 0.0,
                decel_factor: float = margins.REACH_DECEL_FACTOR) -> list[StopModel] | None:
    """How the vehicle stops when moving along each of the table's body directions, allowing
    attitude turns; ``None`` when some direction cannot be stopped at all.

    Per direction, :func:`braking` (straight, or a clean turn first; with ``axis_turns``) is
    evaluated at a reference speed of 0.1 m/s and its (turn time, deceleration) kept: at any other
    speed the same manoeuvre is still available, so the formula of :class:`StopModel` bounds the
    best stop from above. Where :func:`braking` finds no stop (no clean torque to turn with) but
    physics allows a turn with coupled thrusters (:func:`can_stop`: torque of both signs about
    every axis, some zero-torque force), the model is ``"coupled_turn"``: a rest-to-rest turn by
    pi at :attr:`Capability.coupled_alpha` (rate capped at ``FALLBACK_MAX_RATE_RADPS``), coasting
    meanwhile, then braking along the best direction at ``decel_factor`` of its LP value. The
    translation the coupled forces give during that turn is *not* in this model (a rest-to-rest
    turn with opposite couples cancels their velocity, not the distance they move the vehicle
    meanwhile), so this one is no bound: on the RK4 model the fallback travelled further than it
    in 46 of 119 random four-off states, up to 3.45 times (benchmarks/coupled_stops.py; the
    candidate bound it measures and why it is not used: docs/safety.md, "What the monitor cannot
    do"). The monitor's reachability and tube checks keep judging the flight.

    ``rate``: the body rate [rad/s] a turn first has to stop (the flight's rate limit).
    """
    cap = capability(vehicle, healthy, stuck_on)
    if not cap.equilibrium:
        return None
    alpha_c = cap.coupled_alpha
    best_dir, best_acc = cap.best
    out = []
    for d in cap.directions:
        x = np.r_[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.1 * d, 0.0, 0.0, 0.0]
        b = braking(vehicle, x, 0.0, cap.healthy, cap.stuck_on, decel_factor=decel_factor, axis_turns=True)
        if b.strategy in ("straight", "turn_first") and b.decel > 0:
            t_turn = b.turn_time if b.strategy == "straight" else turn_time(b.turn_angle, rate, max(b.turn_alpha, 1e-12))
            out.append(StopModel(d, b.strategy, float(t_turn), float(b.decel)))
        elif alpha_c > 0 and best_acc > 0 and can_stop(vehicle, cap.healthy, cap.stuck_on, 0.1 * d):
            # braking(..., coupled_turns=True)'s last resort, which the monitor uses after a resume
            out.append(StopModel(d, "coupled_turn", float(turn_time(math.pi, rate, alpha_c)), float(best_acc * decel_factor)))
        else:
            return None
    return out


@dataclass(frozen=True)
class ThrustCost:
    """What thrust costs a vehicle with a given health (propellant bookkeeping).

    Attributes:
        per_impulse: [-] largest, over the table directions with a zero-torque force, of the
            least total thrust (sum of the thrusters' forces, stuck-on ones included) that gives
            the full zero-torque force along that direction, per newton of it: N s of thrust per
            N s of impulse (1 along a thruster axis, sqrt 3 along a cube diagonal with all
            thrusters healthy).
        hold_thrust: [N] total thrust at rest: the stuck-on thrusters' own force plus the least
            healthy thrust that cancels their wrench (0 without stuck-on thrusters).
    """

    per_impulse: float
    hold_thrust: float


def thrust_cost(vehicle: Vehicle, healthy=None, stuck_on=None) -> ThrustCost:
    """The :class:`ThrustCost` of ``vehicle`` with these masks (LPs; ``inf`` where impossible)."""
    h, s = health_masks(vehicle, healthy, stuck_on)
    return _thrust_cost(_VehicleKey(vehicle), tuple(bool(b) for b in h), tuple(bool(b) for b in s))


@lru_cache(maxsize=64)
def _thrust_cost(key: _VehicleKey, healthy: tuple, stuck_on: tuple) -> ThrustCost:
    vehicle = key.vehicle
    M = vehicle.allocation
    h, s = np.array(healthy), np.array(stuck_on)
    cap = capability(vehicle, h, s)
    if not cap.equilibrium:
        return ThrustCost(math.inf, math.inf)
    cols = np.flatnonzero(h)
    Mh = M[:, cols]
    bounds = list(zip(np.zeros(len(cols)), vehicle.f_max[cols]))
    w_on = M[:, s] @ vehicle.f_max[s]
    f_on = float(vehicle.f_max[s].sum())

    def least(wrench) -> float:
        if not len(cols):  # no variable at all: as linprog judges it
            res = linprog(np.ones(len(cols)), A_eq=Mh, b_eq=wrench, bounds=bounds, method="highs")
            return float(res.fun) if res.status == 0 else math.inf
        v = _Program(np.ones(len(cols)), Mh, wrench, np.zeros(len(cols)), vehicle.f_max[cols]).minimum()
        return math.inf if v is None else float(v)

    per = 0.0
    for d, a in zip(cap.directions, cap.accel):
        if a <= 0:
            continue
        F = a * vehicle.mass  # the full zero-torque force along d: thrust burnt per N of it
        per = max(per, (least(np.r_[F * d, 0.0, 0.0, 0.0] - w_on) + f_on) / F)
    hold = f_on + least(-w_on) if np.any(s) else 0.0
    return ThrustCost(float(per) if per > 0 else math.inf, float(hold))
