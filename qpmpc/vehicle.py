"""The rigid free-flyer: mass properties, unidirectional thrusters and their allocation matrix."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from . import ranges
from ._checks import finite_matrix, finite_vector
from .errors import InvalidModelError
from .ranges import ranged, ranged_vector

G0 = 9.80665  # standard gravity [m/s^2], for Isp bookkeeping


@dataclass(frozen=True)
class Thruster:
    """One unidirectional thruster.

    Attributes:
        position: point of application in B [m].
        direction: unit vector in B along which the force acts on the body [-].
        f_max: largest force [N]; the thruster gives any force in ``[0, f_max]``.
    """

    position: np.ndarray
    direction: np.ndarray
    f_max: float

    def __post_init__(self):
        p = ranged_vector("position", finite_vector("position", self.position, 3), ranges.COORDINATE)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "direction", direction("direction", self.direction))
        object.__setattr__(self, "f_max", ranged("f_max", self.f_max, ranges.FORCE))


def direction(field: str, value) -> np.ndarray:
    """A read-only unit 3-vector from any non-zero finite 3-vector (a direction: its length carries
    no meaning, so it is normalized), or :class:`InvalidModelError`."""
    d = finite_vector(field, value, 3)
    scale = float(np.max(np.abs(d)))
    if not scale >= 1e-9:
        raise InvalidModelError(field, f"must be a non-zero vector, got {d.tolist()}")
    if abs(float(np.linalg.norm(d / scale)) * scale - 1.0) > 1e-6:
        d = d / scale  # scaled first, so that no square overflows
        d = d / np.linalg.norm(d)
        d.setflags(write=False)
    return d


@dataclass(frozen=True)
class Camera:
    """The inspection sensor: a cone of full angle ``fov_deg`` about ``boresight``, useful between
    ``range[0]`` and ``range[1]`` metres.

    Attributes:
        boresight: unit vector in B (any non-zero vector is normalized: it is a direction).
        fov_deg: full cone angle [deg], in (0, 180).
        range: ``(near, far)`` [m], ``0 < near < far <= 1e4``.
    """

    boresight: np.ndarray
    fov_deg: float
    range: tuple[float, float]

    def __post_init__(self):
        object.__setattr__(self, "boresight", direction("boresight", self.boresight))
        object.__setattr__(self, "fov_deg", ranged("fov_deg", self.fov_deg, ranges.FOV_DEG))
        r = finite_vector("range", self.range, 2)
        ranged_vector("range", r, ranges.CAMERA_RANGE)
        if not r[0] < r[1]:
            raise InvalidModelError("range", f"must be [near, far] with near < far, got {r.tolist()}")
        object.__setattr__(self, "range", (float(r[0]), float(r[1])))


def inertia_problem(J: np.ndarray) -> str | None:
    """What is wrong with a finite 3x3 inertia matrix on its own (None if nothing): it must be
    symmetric and positive definite, and its principal moments obey the triangle inequality."""
    if not np.allclose(J, J.T, rtol=0, atol=1e-9 * max(1.0, np.abs(J).max())):
        return "must be symmetric"
    ev = np.linalg.eigvalsh(0.5 * (J + J.T))
    if ev[0] <= 0:
        return f"must be positive definite, eigenvalues {[float(f'{e:.6g}') for e in ev]}"
    tol = 1e-9 * ev.sum()
    if ev[0] + ev[1] < ev[2] - tol:
        return (f"principal moments {[float(f'{e:.6g}') for e in ev]} break the triangle inequality "
                "(I1 + I2 >= I3)")
    return None


@dataclass(frozen=True)
class Vehicle:
    """Mass properties, size and propulsion of the free-flyer.

    Attributes:
        name: label.
        mass: [kg].
        inertia: 3x3 inertia about the centre of mass, in B [kg m^2].
        radius: radius of the sphere that encloses the vehicle [m].
        isp: specific impulse [s].
        thrusters: in file order; thruster ``i`` is input ``u[i]``.
        v_max: default bound on each component of the velocity in S [m/s].
        w_max: default bound on each component of the body rate [rad/s].
        propellant_mass: propellant in the tank [kg], part of ``mass``; None: not modelled.
        camera: the inspection sensor, or None.

    Every number has a physical range (:mod:`qpmpc.ranges`); the principal moments of inertia lie
    in ``[1e-3, 1] * mass * radius^2`` with ``I1 + I2 + I3 <= 2 mass radius^2`` (the enclosing
    sphere is centred on the centre of mass), and every thruster lies inside that sphere.
    """

    name: str
    mass: float
    inertia: np.ndarray
    radius: float
    isp: float
    thrusters: tuple[Thruster, ...]
    v_max: float
    w_max: float
    propellant_mass: float | None = None
    camera: Camera | None = None
    allocation: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise InvalidModelError("name", f"expected a string, got {type(self.name).__name__}")
        mass = ranged("mass", self.mass, ranges.MASS)
        object.__setattr__(self, "mass", mass)
        radius = ranged("radius", self.radius, ranges.VEHICLE_RADIUS)
        object.__setattr__(self, "radius", radius)
        J = finite_matrix("inertia", self.inertia, (3, 3))
        why = inertia_problem(J)
        if why is not None:
            raise InvalidModelError("inertia", why)
        ev = np.linalg.eigvalsh(J)
        mr2 = mass * radius * radius
        lo, hi = ranges.INERTIA_FRACTION.lo * mr2, ranges.INERTIA_FRACTION.hi * mr2
        if ev[0] < lo or ev[2] > hi * (1 + 1e-9) or ev.sum() > 2.0 * mr2 * (1 + 1e-9):
            raise InvalidModelError(
                "inertia", f"principal moments {[float(f'{e:.6g}') for e in ev]} kg m^2 are not those of a "
                           f"{mass:g} kg body inside its {radius:g} m sphere: each must lie in "
                           f"[{lo:.4g}, {hi:.4g}] (1e-3..1 x mass radius^2) and their sum be <= {2 * mr2:.4g}")
        object.__setattr__(self, "inertia", J)
        object.__setattr__(self, "isp", ranged("isp", self.isp, ranges.ISP))
        object.__setattr__(self, "v_max", ranged("limits.v_max", self.v_max, ranges.SPEED))
        object.__setattr__(self, "w_max", ranged("limits.w_max", self.w_max, ranges.RATE))
        if self.propellant_mass is not None:
            pm = ranged("propellant_mass", self.propellant_mass, ranges.PROPELLANT)
            if pm >= mass:
                raise InvalidModelError("propellant_mass", f"must be less than the vehicle's mass {mass:g} kg "
                                                           f"(which includes it), got {pm:g}")
            object.__setattr__(self, "propellant_mass", pm)
        if self.camera is not None and not isinstance(self.camera, Camera):
            raise InvalidModelError("camera", f"expected a Camera, got {type(self.camera).__name__}")
        thr = tuple(self.thrusters)
        if len(thr) == 0:
            raise InvalidModelError("thrusters", "at least one thruster is needed")
        for i, t in enumerate(thr):
            if not isinstance(t, Thruster):
                raise InvalidModelError(f"thrusters[{i}]", f"expected a Thruster, got {type(t).__name__}")
            d = float(np.linalg.norm(t.position))
            if d > radius * (1 + 1e-9):
                raise InvalidModelError(f"thrusters[{i}].position", f"is {d:.4g} m from the centre of mass, outside "
                                                                   f"the vehicle's {radius:g} m sphere")
        object.__setattr__(self, "thrusters", thr)
        M = allocation_matrix(thr)
        rank = np.linalg.matrix_rank(M, tol=1e-9)
        if rank < 6:
            raise InvalidModelError("thrusters", f"the allocation matrix has rank {rank} < 6: the thrusters cannot produce every force and torque")
        if not positively_spanning(M):
            raise InvalidModelError("thrusters", "the thrusters do not positively span the wrench space: some force or torque direction cannot be produced with non-negative thrusts")
        M.setflags(write=False)
        object.__setattr__(self, "allocation", M)

    @property
    def n_thrusters(self) -> int:
        return len(self.thrusters)

    @property
    def f_max(self) -> np.ndarray:
        """Largest force of each thruster [N], shape ``(n,)``."""
        return np.array([t.f_max for t in self.thrusters])

    def with_mass_properties(self, mass: float, inertia: np.ndarray) -> Vehicle:
        """A copy with other mass and inertia (for plant/model mismatch studies)."""
        return Vehicle(self.name, mass, inertia, self.radius, self.isp, self.thrusters, self.v_max, self.w_max,
                       self.propellant_mass, self.camera)


def allocation_matrix(thrusters) -> np.ndarray:
    """The 6 x n matrix ``M`` with body wrench ``[F_B; tau_B] = M @ u``.

    Column ``i`` is ``[d_i; p_i x d_i]`` for thruster position ``p_i`` and direction ``d_i``.
    """
    cols = [np.concatenate([t.direction, np.cross(t.position, t.direction)]) for t in thrusters]
    return np.array(cols, dtype=float).T


def positively_spanning(M: np.ndarray) -> bool:
    """True if every wrench is a non-negative combination of the columns of ``M``.

    Equivalent (for a rank-6 ``M``): some strictly positive ``u`` has ``M u = 0``. Checked with
    one LP that maximizes the smallest entry of ``u`` subject to ``M u = 0``, ``u <= 1``.
    """
    n = M.shape[1]
    # variables (u_1..u_n, t): maximize t s.t. M u = 0, u_i >= t, 0 <= u <= 1
    c = np.zeros(n + 1)
    c[-1] = -1.0
    A_eq = np.hstack([M, np.zeros((M.shape[0], 1))])
    A_ub = np.hstack([-np.eye(n), np.ones((n, 1))])
    res = linprog(c, A_ub=A_ub, b_ub=np.zeros(n), A_eq=A_eq, b_eq=np.zeros(M.shape[0]),
                  bounds=[(0, 1)] * n + [(None, 1)], method="highs")
    return bool(res.status == 0 and -res.fun > 1e-7)
