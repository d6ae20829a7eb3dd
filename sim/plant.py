r"""The MuJoCo plant: the "real" vehicle the controller flies, with thruster fault injection.

The model is built in code (an MJCF string) from a :class:`qpmpc.Vehicle` and a
:class:`qpmpc.Station`:

* one free body ``vehicle`` whose frame is B (origin at the centre of mass), with the vehicle's
  mass and full inertia tensor at the origin; the free joint is *not* re-aligned with the
  principal axes (``align="false"``), so ``qpos`` is the pose of B itself;
* one site per thruster at its position, its local z axis along the thruster direction, and one
  ``general`` actuator per site with gear ``[0, 0, 1, 0, 0, 0]``: the control value is the force
  [N] along the site's z axis at the site, so MuJoCo produces both the force and its moment
  ``p x d f`` about the centre of mass; control range ``[0, f_max]``;
* the station bodies as static world geoms of their true shapes, placed by ``Body.center`` and
  ``Body.q``;
* zero gravity, no air (density, viscosity and wind 0), no damping or armature, MuJoCo's RK4
  integrator.

Every geom has ``contype = conaffinity = 0``: MuJoCo never computes a contact. Collision and
clearance are judged geometrically by the flight code against the true shapes (the vehicle
sphere against the station bodies); the geoms are there for visualization and for tools that
want to query them.

State conventions are the project's (CONTRACT.md): ``x = [r (S), q (B -> S, scalar last),
v (S), w (B)]``. MuJoCo's free joint stores ``qpos = [r, q_wxyz]`` and
``qvel = [v in world, w in the local body frame]``, which is the same split once the quaternion
is reordered by :mod:`sim.quat` (the only place that does so).

Thrust path, each physics step: command (sanitized once by :meth:`Plant.apply`: non-finite ->
0 N, clipped to ``[0, f_max]``) -> faults active at that step's start time -> the tank (below)
-> ``data.ctrl``.

Propellant (``Vehicle.propellant_mass``, the tank, part of ``mass``; ``None``: not modelled,
never runs dry): each physics step burns ``sum(f) h / (isp g0)``; the vehicle body's MuJoCo mass
is set to the dry mass plus what is left (the tank is taken at the centre of mass: the inertia
tensor and the centre of mass stay); a step that would burn more than is left gives its thrust
in proportion, and an empty tank gives no thrust at all.

Tank gauge (:meth:`Plant.tank_reading_kg`): what a cold-gas vehicle's pressure and temperature
sensors say is left, ``left + b + w``: ``b`` a constant error drawn once per flight (one standard
deviation ``gauge[0]`` times the full tank: a transducer's accuracy is a fraction of its full
scale), ``w`` white noise per reading (``gauge[1]`` times the tank), both from the plant's seed
(a stream of its own: the rest of the plant is deterministic). :data:`DEFAULT_TANK_GAUGE` is a
0.5 % bias and 0.2 % noise (2.5 g and 1 g of the reference 0.5 kg tank). The monitor compares it with its own
count of the propellant used (:mod:`safety.tank`).
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass
from typing import Iterable, Mapping
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np

from qpmpc.station import Box, Capsule, Cylinder, Sphere, Station
from qpmpc.vehicle import G0, Vehicle
from safety.tank import gauge_sigmas

from .quat import from_mujoco, to_mujoco

__all__ = ["FaultSpec", "Plant", "PlantDiverged", "build_mjcf"]

log = logging.getLogger(__name__)

FAULT_KINDS = ("off", "on")
#: a command this far outside ``[0, f_max]`` [N] is counted as clipped (it is always clipped);
#: QP solvers routinely overshoot their bounds by their tolerance, which is not worth counting
CLIP_COUNT_TOL = 1e-6
#: a position [m], velocity [m/s] or body rate [rad/s] beyond this is no longer physical for an
#: inspector near a station: the integration has diverged (MuJoCo's own test is 1e10)
DIVERGED_STATE = 1e6

#: MuJoCo warnings that mean it found a NaN, inf or huge value and (unless disabled) silently
#: reset its data to the model's initial state
_DIVERGENCE_WARNINGS = {
    mujoco.mjtWarning.mjWARN_BADQPOS: "QPOS",
    mujoco.mjtWarning.mjWARN_BADQVEL: "QVEL",
    mujoco.mjtWarning.mjWARN_BADQACC: "QACC",
    mujoco.mjtWarning.mjWARN_BADCTRL: "CTRL",
}


class PlantDiverged(RuntimeError):
    """The simulated state became NaN, infinite or huge (the flight is no longer physical)."""


# --------------------------------------------------------------------------------------------
# Faults
# --------------------------------------------------------------------------------------------

def _index(field_name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"FaultSpec.{field_name}: thruster index {value!r} is not an integer")
    i = int(value)
    if i < 0:
        raise ValueError(f"FaultSpec.{field_name}: thruster index {i} is negative")
    return i


@dataclass(frozen=True)
class FaultSpec:
    """A thruster fault.

    Attributes:
        thrusters: indices (from 0, vehicle file order) of the thrusters that get stuck.
        onset_s: sim time [s] from which the fault acts (before it the thrusters are healthy).
        kind: ``"off"`` (stuck off: 0 N whatever the command) or ``"on"`` (stuck on: ``f_max``
            whatever the command), for ``thrusters``.
        scale: optional ``{index: factor}``; from the onset the thrust of ``index`` is multiplied
            by ``factor >= 0`` (a degraded, ``< 1``, or over-performing, ``> 1``, thruster). It is
            applied after the stuck override, so a stuck-on thruster with a scale gives
            ``factor * f_max``.

    The ranges of the indices are checked against the vehicle by :meth:`check` (called by
    :meth:`Plant.inject`).
    """

    thrusters: tuple[int, ...] = ()
    onset_s: float = 0.0
    kind: str = "off"
    scale: Mapping[int, float] | None = None

    def __post_init__(self):
        raw = self.thrusters
        if isinstance(raw, (numbers.Integral, str, bytes)):
            raw = (raw,) if isinstance(raw, numbers.Integral) else raw
        try:
            thr = tuple(_index("thrusters", i) for i in raw)
        except TypeError:
            raise ValueError(f"FaultSpec.thrusters: expected a sequence of thruster indices, got {self.thrusters!r}") from None
        dup = sorted({i for i in thr if thr.count(i) > 1})
        if dup:
            raise ValueError(f"FaultSpec.thrusters: thruster index {dup[0]} is listed more than once")
        object.__setattr__(self, "thrusters", thr)
        if isinstance(self.onset_s, bool) or not isinstance(self.onset_s, numbers.Real):
            raise ValueError(f"FaultSpec.onset_s: expected a number of seconds, got {self.onset_s!r}")
        onset = float(self.onset_s)
        if not math.isfinite(onset) or onset < 0:
            raise ValueError(f"FaultSpec.onset_s: must be finite and >= 0 [s], got {onset}")
        object.__setattr__(self, "onset_s", onset)
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"FaultSpec.kind: must be one of {FAULT_KINDS}, got {self.kind!r}")
        if self.scale is not None:
            if not isinstance(self.scale, Mapping):
                raise ValueError(f"FaultSpec.scale: expected a mapping {{index: factor}}, got {self.scale!r}")
            sc = {}
            for k, v in self.scale.items():
                i = _index("scale", k)
                if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(float(v)) or float(v) < 0:
                    raise ValueError(f"FaultSpec.scale[{i}]: factor must be a finite number >= 0, got {v!r}")
                sc[i] = float(v)
            object.__setattr__(self, "scale", sc)

    def indices(self) -> tuple[int, ...]:
        """Every thruster index the fault names (stuck ones, then scaled ones)."""
        return self.thrusters + tuple(self.scale or ())

    def check(self, n_thrusters: int) -> None:
        """ValueError naming the first index outside ``0 .. n_thrusters - 1``."""
        for name, idx in (("thrusters", self.thrusters), ("scale", tuple(self.scale or ()))):
            for i in idx:
                if i >= n_thrusters:
                    raise ValueError(f"FaultSpec.{name}: thruster index {i} is out of range: "
                                     f"the vehicle has {n_thrusters} thrusters (0 .. {n_thrusters - 1})")


# --------------------------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------------------------

def _f(values) -> str:
    """Numbers for an MJCF attribute at full double precision (repr round-trips exactly)."""
    return " ".join(repr(float(v)) for v in np.atleast_1d(np.asarray(values, dtype=float)))


def _shape_geom(shape) -> tuple[str, np.ndarray]:
    """MuJoCo geom type and ``size`` of a station shape (MuJoCo wants half lengths)."""
    if isinstance(shape, Sphere):
        return "sphere", np.array([shape.radius])
    if isinstance(shape, Cylinder):  # axis local z, length end to end
        return "cylinder", np.array([shape.radius, 0.5 * shape.length])
    if isinstance(shape, Capsule):  # length = straight part; MuJoCo's half-length is of that part too
        return "capsule", np.array([shape.radius, 0.5 * shape.length])
    if isinstance(shape, Box):  # full edge lengths
        return "box", 0.5 * np.asarray(shape.size, dtype=float)
    if hasattr(shape, "vertices") and hasattr(shape, "faces"):  # a mesh: an <asset> mesh, no size
        return "mesh", np.zeros(0)
    raise TypeError(f"unknown station shape {type(shape).__name__}")


def _mesh_asset(name: str, shape) -> str:
    """An MJCF ``<mesh>`` asset with the vertices and faces inline (visual: station geoms never collide)."""
    v = " ".join(repr(float(x)) for x in np.asarray(shape.vertices, dtype=float).ravel())
    f = " ".join(str(int(i)) for i in np.asarray(shape.faces).ravel())
    return f'    <mesh name={quoteattr(name)} vertex="{v}" face="{f}" inertia="shell"/>'


def _assets_block(assets: list) -> str:
    return "" if not assets else "  <asset>\n" + "\n".join(assets) + "\n  </asset>\n"


def build_mjcf(vehicle: Vehicle, station: Station, physics_dt: float) -> str:
    """The MJCF text of the plant: the vehicle as a free body with thruster actuators, the station as static geoms."""
    J = np.asarray(vehicle.inertia, dtype=float)
    full = [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]
    station_geoms, assets = [], []
    for b in station.bodies:
        gtype, size = _shape_geom(b.shape)
        if gtype == "mesh":
            assets.append(_mesh_asset("mesh/" + b.name, b.shape))
            shape_attr = f'mesh={quoteattr("mesh/" + b.name)}'
        else:
            shape_attr = f'size="{_f(size)}"'
        station_geoms.append(
            f'    <geom name={quoteattr("station/" + b.name)} type="{gtype}" {shape_attr} '
            f'pos="{_f(b.center)}" quat="{_f(to_mujoco(b.q))}" contype="0" conaffinity="0" '
            f'group="1" rgba="0.7 0.7 0.75 1"/>')
    sites, acts = [], []
    for i, t in enumerate(vehicle.thrusters):
        sites.append(f'      <site name="thruster{i}" pos="{_f(t.position)}" zaxis="{_f(t.direction)}" '
                     f'size="0.01 0.01 0.03" type="capsule" rgba="1 0.4 0 1"/>')
        acts.append(f'    <general name="thruster{i}" site="thruster{i}" gear="0 0 1 0 0 0" dyntype="none" '
                    f'gaintype="fixed" gainprm="1" biastype="none" ctrllimited="true" '
                    f'ctrlrange="0 {_f(t.f_max)}"/>')
    nl = "\n"
    return f"""<mujoco model="qpmpc-plant">
  <compiler angle="radian" inertiafromgeom="false" alignfree="false"/>
  <option timestep="{_f(physics_dt)}" gravity="0 0 0" integrator="RK4" density="0" viscosity="0"
          wind="0 0 0" magnetic="0 0 0"/>
{_assets_block(assets)}  <worldbody>
{nl.join(station_geoms)}
    <body name="vehicle" pos="0 0 0">
      <freejoint name="vehicle" align="false"/>
      <inertial pos="0 0 0" mass="{_f(vehicle.mass)}" fullinertia="{_f(full)}"/>
      <geom name="vehicle" type="sphere" size="{_f(vehicle.radius)}" contype="0" conaffinity="0"
            group="2" rgba="0.2 0.5 0.9 0.4"/>
{nl.join(sites)}
    </body>
  </worldbody>
  <actuator>
{nl.join(acts)}
  </actuator>
</mujoco>
"""


# --------------------------------------------------------------------------------------------
# Plant
# --------------------------------------------------------------------------------------------

#: the tank gauge's error, one standard deviation each, as fractions of the full tank:
#: ``(constant bias, white noise per reading)``
DEFAULT_TANK_GAUGE = (0.005, 0.002)


@dataclass
class _ActiveFault:
    spec: FaultSpec
    k_onset: int  # first physics step (counted from t = 0) at which the fault acts


class Plant:
    """The MuJoCo plant of one vehicle near one station.

    Args:
        vehicle: the vehicle the controller believes in (its thruster layout defines ``u``).
        station: the station; its bodies become static geoms.
        control_rate_hz: rate of :meth:`advance` [Hz]; the command is held for ``1 / rate`` [s].
        physics_dt: requested MuJoCo time step [s]; rounded so that a whole number of steps
            fills one control period (the value used is :attr:`physics_dt`).
        plant_vehicle: the vehicle actually simulated (other mass, inertia, thruster geometry)
            for model-mismatch studies; it must have the same number of thrusters. Default:
            ``vehicle``.
        seed: seeds :attr:`rng`, reserved for stochastic plant effects, and the tank gauge's
            errors (a stream of their own); the dynamics are deterministic.
        gauge: the tank gauge's error sigmas ``(bias, noise)`` as fractions of the full tank
            (:meth:`tank_reading_kg`); ``(0, 0)``: an exact gauge.
        faults: a :class:`FaultSpec` or several, injected at construction.

    Attributes:
        model, data: the ``mujoco.MjModel`` / ``mujoco.MjData`` (for viewers and advanced use;
            they hold MuJoCo's conventions: scalar-first quaternions).
        n_nonfinite_commands: command entries that were NaN or infinite (replaced by 0 N).
        n_clipped_commands: finite command entries outside ``[0, f_max]`` by more than
            :data:`CLIP_COUNT_TOL` (every command is clipped; only these are counted).
    """

    def __init__(self, vehicle: Vehicle, station: Station, *, control_rate_hz: float = 10.0,
                 physics_dt: float = 0.005, plant_vehicle: Vehicle | None = None, seed: int = 0,
                 faults: FaultSpec | Iterable[FaultSpec] = (), gauge=DEFAULT_TANK_GAUGE):
        if not isinstance(vehicle, Vehicle):
            raise TypeError(f"vehicle: expected a qpmpc.Vehicle, got {type(vehicle).__name__}")
        if not isinstance(station, Station):
            raise TypeError(f"station: expected a qpmpc.Station, got {type(station).__name__}")
        pv = vehicle if plant_vehicle is None else plant_vehicle
        if not isinstance(pv, Vehicle):
            raise TypeError(f"plant_vehicle: expected a qpmpc.Vehicle, got {type(pv).__name__}")
        if pv.n_thrusters != vehicle.n_thrusters:
            raise ValueError(f"plant_vehicle has {pv.n_thrusters} thrusters, the vehicle {vehicle.n_thrusters}")
        rate = float(control_rate_hz)
        if not math.isfinite(rate) or rate <= 0:
            raise ValueError(f"control_rate_hz must be finite and > 0 [Hz], got {control_rate_hz}")
        h = float(physics_dt)
        if not math.isfinite(h) or h <= 0:
            raise ValueError(f"physics_dt must be finite and > 0 [s], got {physics_dt}")
        self.vehicle = vehicle
        self.plant_vehicle = pv
        self.station = station
        self.control_dt = 1.0 / rate
        self.n_substeps = max(1, int(round(self.control_dt / h)))
        self.physics_dt = self.control_dt / self.n_substeps
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.mjcf = build_mjcf(pv, station, self.physics_dt)
        self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        self.data = mujoco.MjData(self.model)
        self.f_max = pv.f_max.copy()
        self._f_limit = self.f_max.copy()  # the ctrlrange upper bound (f_max, widened by scale > 1)
        self._faults: list[_ActiveFault] = []
        self.n_nonfinite_commands = 0
        self.n_clipped_commands = 0
        self._k = 0
        self._impulse = 0.0
        self._command = np.zeros(self.n_thrusters)
        self._applied = np.zeros(self.n_thrusters)
        self._mean = np.zeros(self.n_thrusters)
        self._body = int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "vehicle"))
        self._mass_full = float(self.model.body_mass[self._body])
        self._tank = None if pv.propellant_mass is None else float(pv.propellant_mass)
        self._left = self._tank
        self._burn_per_Ns = 1.0 / (float(pv.isp) * G0)  # kg of propellant per N s
        self.empty_at_s: float | None = None  #: sim time the tank ran dry [s] (None: not yet / not modelled)
        self.gauge = gauge_sigmas(gauge, "gauge")
        self._gauge_kg = tuple(v * (self._tank or 0.0) for v in self.gauge)  # the sigmas in kg
        for f in (faults,) if isinstance(faults, FaultSpec) else tuple(faults):
            self.inject(f)
        self.reset(np.r_[np.zeros(3), 0.0, 0.0, 0.0, 1.0, np.zeros(6)])

    # ---- properties -------------------------------------------------------------------------
    @property
    def n_thrusters(self) -> int:
        return self.vehicle.n_thrusters

    @property
    def t(self) -> float:
        """Sim time [s] since the last :meth:`reset` (counted in physics steps, no drift)."""
        return self._k * self.physics_dt

    @property
    def command(self) -> np.ndarray:
        """The last command after sanitizing (non-finite -> 0, clipped to ``[0, f_max]``) [N]."""
        return self._command.copy()

    @property
    def applied_forces(self) -> np.ndarray:
        """Thrust [N] the thrusters produce *now* (at :attr:`t`): the held command after clipping and faults."""
        return self._applied.copy()

    @property
    def mean_forces(self) -> np.ndarray:
        """Thrust [N] averaged over the last :meth:`advance` (differs from the held value only if a fault began inside it)."""
        return self._mean.copy()

    @property
    def impulse_Ns(self) -> float:
        """Time integral of the sum of the applied thruster forces since :meth:`reset` [N s]."""
        return self._impulse

    @property
    def propellant_kg(self) -> float:
        """Propellant used since :meth:`reset`: ``impulse_Ns / (isp g0)`` [kg]."""
        return self._impulse / (self.plant_vehicle.isp * G0)

    @property
    def propellant_left_kg(self) -> float | None:
        """Propellant left in the tank [kg]; ``None`` when the vehicle does not model it."""
        return None if self._left is None else max(self._left, 0.0)

    def tank_reading_kg(self) -> float | None:
        """The tank gauge now [kg]: what is left plus the gauge's bias and a fresh draw of its
        noise (module docstring); ``None`` when the vehicle does not model the tank."""
        if self._left is None:
            return None
        return float(max(self._left, 0.0) + self._gauge_bias + self._gauge_kg[1] * self._gauge_rng.standard_normal())

    @property
    def mass_kg(self) -> float:
        """The vehicle's mass now [kg] (falls as propellant burns)."""
        return float(self.model.body_mass[self._body])

    @property
    def faults(self) -> tuple[FaultSpec, ...]:
        return tuple(a.spec for a in self._faults)

    # ---- state ------------------------------------------------------------------------------
    def reset(self, x0) -> None:
        """Start over at time 0 from the 13-state ``x0 = [r, q (scalar last), v (S), w (B)]``.

        Resets the clock, the command (0 N), the impulse and the command counters; injected
        faults stay (their onsets count from the new time 0). ``q`` must be a unit quaternion
        to 1e-6 (it is then normalized exactly).
        """
        x = np.asarray(x0, dtype=float)
        if x.shape != (13,):
            raise ValueError(f"x0: expected a 13-state [r, q, v, w], got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"x0: must be finite, got {x.tolist()}")
        nq = float(np.linalg.norm(x[3:7]))
        if abs(nq - 1.0) > 1e-6:
            raise ValueError(f"x0: the quaternion x0[3:7] must have unit norm, |q| = {nq:.9g}")
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[0:3] = x[0:3]
        self.data.qpos[3:7] = to_mujoco(x[3:7] / nq)
        self.data.qvel[0:3] = x[7:10]
        self.data.qvel[3:6] = x[10:13]
        self._k = 0
        self._impulse = 0.0
        self._left = self._tank
        self.empty_at_s = None
        # the gauge's errors start over with the flight (same seed, same readings)
        self._gauge_rng = np.random.default_rng(np.random.SeedSequence([0 if self.seed is None else int(self.seed), 0x7a4c]))
        self._gauge_bias = self._gauge_kg[0] * float(self._gauge_rng.standard_normal())
        self.model.body_mass[self._body] = self._mass_full
        self.n_nonfinite_commands = 0
        self.n_clipped_commands = 0
        self._command = np.zeros(self.n_thrusters)
        self._applied = self._thrust(self._k)
        self._mean = self._applied.copy()
        self.data.ctrl[:] = self._applied
        mujoco.mj_forward(self.model, self.data)

    def state(self) -> np.ndarray:
        """The 13-state in the project's conventions: ``[r (S), q (B -> S, scalar last, unit), v (S), w (B)]``."""
        qpos, qvel = self.data.qpos, self.data.qvel
        q = from_mujoco(qpos[3:7])
        q = q / np.linalg.norm(q)
        # free joint: qvel[0:3] = world-frame velocity of the body origin (= CoM), qvel[3:6] = body rate in B
        return np.concatenate([qpos[0:3], q, qvel[0:3], qvel[3:6]])

    # ---- thrust -----------------------------------------------------------------------------
    def apply(self, u) -> None:
        """Command thruster forces ``u`` [N], shape ``(n,)``, held until the next call.

        Non-finite entries become 0 N (counted in :attr:`n_nonfinite_commands`), the rest is
        clipped to ``[0, f_max]`` (counted in :attr:`n_clipped_commands` when outside by more
        than :data:`CLIP_COUNT_TOL`). A wrong shape is a programming error: ValueError.
        """
        try:
            u = np.array(u, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"u: expected {self.n_thrusters} numbers, got {u!r}") from None
        if u.shape != (self.n_thrusters,):
            raise ValueError(f"u: expected shape ({self.n_thrusters},), got {u.shape}")
        bad = ~np.isfinite(u)
        if bad.any():
            if self.n_nonfinite_commands == 0:
                log.warning("non-finite thruster command %s at t = %.3f s replaced by 0 N", u.tolist(), self.t)
            self.n_nonfinite_commands += int(bad.sum())
            u[bad] = 0.0
        out = (u < -CLIP_COUNT_TOL) | (u > self.f_max + CLIP_COUNT_TOL)
        self.n_clipped_commands += int(out.sum())
        self._command = np.clip(u, 0.0, self.f_max)
        self._applied = self._thrust(self._k)
        self.data.ctrl[:] = self._applied

    def _thrust(self, k: int) -> np.ndarray:
        """Thrust [N] at physics step ``k``: the held command with the faults active at step ``k``
        (none at all once the tank is empty)."""
        if self._left is not None and self._left <= 0.0:
            return np.zeros(self.n_thrusters)
        f = self._command.copy()
        for a in self._faults:
            if k < a.k_onset:
                continue
            s = a.spec
            if s.thrusters:
                f[list(s.thrusters)] = 0.0 if s.kind == "off" else self.f_max[list(s.thrusters)]
            for i, factor in (s.scale or {}).items():
                f[i] *= factor
        return f

    def inject(self, fault: FaultSpec) -> None:
        """Add a fault. It acts from the first physics step that starts at or after ``fault.onset_s``.

        Faults are applied in injection order, so a later fault on the same thruster wins.
        """
        if not isinstance(fault, FaultSpec):
            raise TypeError(f"fault: expected a FaultSpec, got {type(fault).__name__}")
        fault.check(self.n_thrusters)
        k_onset = int(math.ceil(fault.onset_s / self.physics_dt - 1e-9))
        self._faults.append(_ActiveFault(fault, k_onset))
        # a thruster that over-performs (scale > 1) may exceed f_max: widen its ctrlrange
        for i, factor in (fault.scale or {}).items():
            self._f_limit[i] = max(self._f_limit[i], factor * self._f_limit[i])
            self.model.actuator_ctrlrange[i, 1] = self._f_limit[i]
        self._applied = self._thrust(self._k)
        self.data.ctrl[:] = self._applied

    # ---- time -------------------------------------------------------------------------------
    def advance(self) -> None:
        """Integrate one control period (``n_substeps`` MuJoCo RK4 steps) with the command held.

        The thrust is re-evaluated at the start of each physics step (so a fault's onset takes
        effect to within one ``physics_dt``) and held over it; the impulse sums ``f * physics_dt``.

        Raises:
            PlantDiverged: the state went NaN, infinite or huge (MuJoCo's warnings are read, since
                it would otherwise reset the vehicle silently).
        """
        m, d = self.model, self.data
        total = np.zeros(self.n_thrusters)
        for _ in range(self.n_substeps):
            f = self._thrust(self._k)
            if self._left is not None:
                f = self._burn(f)
            d.ctrl[:] = f
            mujoco.mj_step(m, d)
            self._k += 1
            total += f
            self._impulse += float(f.sum()) * self.physics_dt
        if self._left is not None:  # the mass now (the last step flew with its mean)
            m.body_mass[self._body] = self._mass_full - self._tank + self._left
        self._check_diverged()
        self._mean = total / self.n_substeps
        self._applied = self._thrust(self._k)
        d.ctrl[:] = self._applied

    def _burn(self, f: np.ndarray) -> np.ndarray:
        """Take one physics step's propellant for thrust ``f`` from the tank (the thrust scaled
        down when less is left than it needs) and set the vehicle's MuJoCo mass for the step to
        its mean over the step (second-order accurate: the rocket equation to ~1e-9 m/s)."""
        need = float(f.sum()) * self.physics_dt * self._burn_per_Ns
        if need <= 0.0:
            self.model.body_mass[self._body] = self._mass_full - self._tank + self._left
            return f
        before = self._left
        if need >= self._left:
            f = f * (self._left / need)
            self._left = 0.0
            if self.empty_at_s is None:
                self.empty_at_s = self.t
                log.warning("the propellant tank ran dry at t = %.3f s: no more thrust", self.t)
        else:
            self._left -= need
        self.model.body_mass[self._body] = self._mass_full - self._tank + 0.5 * (before + self._left)
        return f

    def _check_diverged(self) -> None:
        """Raise :class:`PlantDiverged` when MuJoCo met a NaN, inf or huge value in this run
        (its warning counters; it then resets its data silently) or the state is non-finite or
        beyond :data:`DIVERGED_STATE`."""
        d = self.data
        t0 = self.t - self.control_dt
        for w, name in _DIVERGENCE_WARNINGS.items():
            if d.warning[int(w)].number > 0:
                raise PlantDiverged(f"the plant diverged between t = {t0:.3f} and {self.t:.3f} s: MuJoCo found a NaN, "
                                    f"inf or huge value in {name} (and reset its state)")
        qpos, qvel = d.qpos, d.qvel
        if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))):
            raise PlantDiverged(f"the plant diverged between t = {t0:.3f} and {self.t:.3f} s: the state is not finite")
        big = max(float(np.max(np.abs(qpos[0:3]))), float(np.max(np.abs(qvel))))
        if big > DIVERGED_STATE:
            raise PlantDiverged(f"the plant diverged between t = {t0:.3f} and {self.t:.3f} s: a state component reached "
                                f"{big:.3g} (> {DIVERGED_STATE:g} m or m/s or rad/s)")

    def step(self, u) -> np.ndarray:
        """:meth:`apply` ``u``, :meth:`advance`, and return the new :meth:`state`."""
        self.apply(u)
        self.advance()
        return self.state()
