"""One flight's dispersions, as :func:`sim.flight.fly` applies them (``FlightConfig`` fields).

* ``x0_offset`` (9 numbers): the initial state's error from the first inspection point at rest:
  position [m] and velocity [m/s] in S, attitude as a body-frame rotation vector [rad]
  (``q0 = q_point * Exp(dtheta)``).
* ``mass_scale``, ``inertia_scale``: the plant's mass and inertia over the model's (the
  controller and the monitor keep the vehicle file's; the plant flies the scaled copy).
* ``nav_noise`` (4 sigmas: position m, velocity m/s, attitude rad, rate rad/s) and ``nav_bias``
  (12 numbers: position, velocity in S, attitude rotation vector in B, rate in B): the state the
  controller *and* the monitor see is ``measure(x)``: the true state plus the constant bias plus
  white noise drawn afresh each control step from ``numpy.random.default_rng(nav_seed)``
  (attitude: ``q * Exp(bias + noise)``). The logs, the metrics and the completion rule use the
  true state.

The campaign draws these (``sim.campaign.draws``); ``qpmpc run --draw FILE`` reads them from a
draw file (:func:`draw_kwargs`).
"""

from __future__ import annotations

import math

import numpy as np

from qpmpc.rotation import quat_exp, quat_mul


def _vector(name: str, v, n: int) -> np.ndarray:
    a = np.zeros(n) if v is None or len(v) == 0 else np.asarray(v, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"FlightConfig.{name}: expected {n} finite numbers, got {v!r}")
    return a


def initial_state(r0, q0, x0_offset=()) -> np.ndarray:
    """The 13-state the flight starts from: the point's pose at rest plus ``x0_offset``."""
    d = _vector("x0_offset", x0_offset, 9)
    q = quat_mul(np.asarray(q0, dtype=float), quat_exp(d[6:9]))
    return np.r_[np.asarray(r0, dtype=float) + d[0:3], q / np.linalg.norm(q), d[3:6], np.zeros(3)]


def plant_vehicle(vehicle, mass_scale: float = 1.0, inertia_scale: float = 1.0):
    """The vehicle the plant flies (None: the model's own, when both scales are 1)."""
    for name, s in (("mass_scale", mass_scale), ("inertia_scale", inertia_scale)):
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not math.isfinite(s) or s <= 0:
            raise ValueError(f"FlightConfig.{name}: expected a finite factor > 0, got {s!r}")
    if mass_scale == 1.0 and inertia_scale == 1.0:
        return None
    return vehicle.with_mass_properties(vehicle.mass * mass_scale, np.asarray(vehicle.inertia) * inertia_scale)


class Navigation:
    """The navigation error of one flight: ``measure(x)`` is what the controller and monitor see."""

    def __init__(self, noise=(), bias=(), seed: int = 0):
        self.sigma = _vector("nav_noise", noise, 4)
        if np.any(self.sigma < 0):
            raise ValueError(f"FlightConfig.nav_noise: sigmas must be >= 0, got {self.sigma.tolist()}")
        self.bias = _vector("nav_bias", bias, 12)
        self.active = bool(np.any(self.sigma > 0) or np.any(self.bias != 0))
        self.rng = np.random.default_rng(int(seed))
        self._per_axis = np.repeat(self.sigma, 3)

    def measure(self, x: np.ndarray) -> np.ndarray:
        """The measured 13-state (``x`` itself when there is no navigation error)."""
        if not self.active:
            return x
        e = self.bias + self._per_axis * self.rng.standard_normal(12)
        q = quat_mul(x[3:7], quat_exp(e[6:9]))
        return np.r_[x[0:3] + e[0:3], q / np.linalg.norm(q), x[7:10] + e[3:6], x[10:13] + e[9:12]]


def draw_kwargs(path) -> dict:
    """The ``FlightConfig`` fields of a campaign's draw file (``qpmpc run --draw FILE``); ``{}`` for None."""
    if path is None:
        return {}
    from .campaign.draws import read_draw_file

    return read_draw_file(path)
