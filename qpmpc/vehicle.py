"""The rigid free-flyer: mass properties, unidirectional thrusters and their allocation matrix."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from ._checks import finite_matrix, finite_vector, positive
from .errors import InvalidModelError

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
        object.__setattr__(self, "position", finite_vector("position", self.position, 3))
        d = finite_vector("direction", self.direction, 3)
        n = float(np.linalg.norm(d))
        if n < 1e-9:
            raise InvalidModelError("direction", f"must be a non-zero vector, got {d.tolist()}")
        if abs(n - 1.0) > 1e-6:
            d = d / n  # a direction, not a quaternion: its length carries no meaning
            d.setflags(write=False)
        object.__setattr__(self, "direction", d)
        object.__setattr__(self, "f_max", positive("f_max", self.f_max))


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
    """

    name: str
    mass: float
    inertia: np.ndarray
    radius: float
    isp: float
    thrusters: tuple[Thruster, ...]
    v_max: float
    w_max: float
    allocation: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "mass", positive("mass", self.mass))
        J = finite_matrix("inertia", self.inertia, (3, 3))
        if not np.allclose(J, J.T, rtol=0, atol=1e-9 * max(1.0, np.abs(J).max())):
            raise InvalidModelError("inertia", "must be symmetric")
        ev = np.linalg.eigvalsh(J)
        if ev[0] <= 0:
            raise InvalidModelError("inertia", f"must be positive definite, eigenvalues {np.round(ev, 9).tolist()}")
        # principal moments of a real body obey the triangle inequality
        tol = 1e-9 * ev.sum()
        if ev[0] + ev[1] < ev[2] - tol:
            raise InvalidModelError("inertia", f"principal moments {np.round(ev, 6).tolist()} break the triangle inequality (I1 + I2 >= I3)")
        object.__setattr__(self, "inertia", J)
        object.__setattr__(self, "radius", positive("radius", self.radius))
        object.__setattr__(self, "isp", positive("isp", self.isp))
        object.__setattr__(self, "v_max", positive("limits.v_max", self.v_max))
        object.__setattr__(self, "w_max", positive("limits.w_max", self.w_max))
        thr = tuple(self.thrusters)
        if len(thr) == 0:
            raise InvalidModelError("thrusters", "at least one thruster is needed")
        for i, t in enumerate(thr):
            if not isinstance(t, Thruster):
                raise InvalidModelError(f"thrusters[{i}]", f"expected a Thruster, got {type(t).__name__}")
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

    def with_mass_properties(self, mass: float, inertia: np.ndarray) -> "Vehicle":
        """A copy with other mass and inertia (for plant/model mismatch studies)."""
        return Vehicle(self.name, mass, inertia, self.radius, self.isp, self.thrusters, self.v_max, self.w_max)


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
