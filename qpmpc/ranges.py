"""The physical range of every number a vehicle, station or mission holds.

One table, read by the value objects' ``__post_init__`` (so the Python API refuses absurd values,
raising :class:`~qpmpc.errors.InvalidModelError` with the field named) and by the file models of
``sim.files`` (so a file gets an ``error:`` line naming the field, and the published JSON Schemas
carry the same bounds). The ranges are wide enough for any free-flyer and station we can imagine
and narrow enough that nothing downstream overflows, divides by a vanishing number or asks the
plant for a time step it cannot take (``mass: 1e300``, ``t: 1e300``, ``v_max: 1e300`` once did).
Documented in ``docs/files.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

from ._checks import finite_number
from .errors import InvalidModelError


@dataclass(frozen=True)
class Range:
    """``lo <= x <= hi`` (``lo < x`` when ``lo_open``, ``x < hi`` when ``hi_open``), in ``unit``."""

    lo: float
    hi: float
    unit: str
    lo_open: bool = False
    hi_open: bool = False

    def text(self) -> str:
        lo = "(" if self.lo_open else "["
        hi = ")" if self.hi_open else "]"
        return f"{lo}{self.lo:g}, {self.hi:g}{hi} {self.unit}".rstrip()

    def contains(self, v: float) -> bool:
        return (v > self.lo if self.lo_open else v >= self.lo) and (v < self.hi if self.hi_open else v <= self.hi)

    def problem(self, v: float) -> str | None:
        """None if ``v`` is inside, else what is wrong (in the project's message style)."""
        if self.contains(v):
            return None
        if v <= 0 and (self.lo > 0 or (self.lo == 0 and self.lo_open)):
            return f"must be > 0, got {v:g} (accepted: {self.text()})"
        if v < 0 and self.lo == 0:
            return f"must be >= 0, got {v:g} (accepted: {self.text()})"
        return f"must be in {self.text()}, got {v:g}"


#: vehicle mass [kg] (the whole vehicle, propellant included)
MASS = Range(0.01, 1e4, "kg")
#: vehicle enclosing-sphere radius [m]
VEHICLE_RADIUS = Range(0.01, 10.0, "m")
#: specific impulse [s]
ISP = Range(1.0, 1e4, "s")
#: thruster force [N]
FORCE = Range(0.0, 1e3, "N", lo_open=True)
#: velocity bound [m/s]
SPEED = Range(0.0, 10.0, "m/s", lo_open=True)
#: body-rate bound [rad/s]
RATE = Range(0.0, 10.0, "rad/s", lo_open=True)
#: every coordinate of a position (station frame or body frame) [m]
COORDINATE = Range(-1e4, 1e4, "m")
#: sizes: shape radii, lengths, edges, ellipsoid semi-axes, keep-in radii [m]
SIZE = Range(1e-3, 1e4, "m")
#: keep-out ellipsoid semi-axes [m] (a derived one exceeds the shape by the vehicle radius)
SEMI_AXIS = Range(1e-3, 1e5, "m")
#: arrival time [s]
TIME = Range(0.0, 1e6, "s")
#: linger time [s]
DURATION = Range(0.0, 1e6, "s")
#: propellant in the tank [kg]
PROPELLANT = Range(0.0, 1e4, "kg", lo_open=True)
#: camera full field of view [deg] (a cone, not a half-space)
FOV_DEG = Range(0.0, 180.0, "deg", lo_open=True, hi_open=True)
#: camera range ends [m]
CAMERA_RANGE = Range(0.0, 1e4, "m", lo_open=True)
#: each principal moment of inertia, as a fraction of mass * radius^2 (the upper end is the
#: physical bound: all mass inside the sphere of ``radius`` about the centre of mass gives
#: I_i <= m R^2, and I1 + I2 + I3 <= 2 m R^2)
INERTIA_FRACTION = Range(1e-3, 1.0, "")


def ranged(field: str, value, rng: Range) -> float:
    """``value`` as a float inside ``rng``, or :class:`InvalidModelError` naming ``field``."""
    v = finite_number(field, value)
    why = rng.problem(v)
    if why is not None:
        raise InvalidModelError(field, why)
    return v


def ranged_vector(field: str, arr, rng: Range):
    """Raise :class:`InvalidModelError` if any entry of the finite array ``arr`` is outside ``rng``."""
    for x in arr.ravel():
        why = rng.problem(float(x))
        if why is not None:
            raise InvalidModelError(field, f"each entry {why}, in {_list(arr)}")
    return arr


def _list(arr) -> str:
    vals = [f"{float(x):g}" for x in arr.ravel()]
    return "[" + ", ".join(vals) + "]" if len(vals) <= 9 else "[" + ", ".join(vals[:9]) + ", ...]"
