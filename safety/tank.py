r"""The tank gauge against the vehicle's own propellant count: what no estimate from motion sees.

The monitor counts the propellant the vehicle used from the commands it sent (plus the force of
thrusters known or suspected stuck on, :attr:`safety.monitor.Monitor.impulse_used_Ns`). Two
thrusters stuck on whose forces and torques cancel (an opposite pair: 0 and 2, 8 and 10, 9 and 11
of the default vehicle) have no signature in the motion at all: from the states and commands
they look exactly like the pair stuck *off* (the same residual at every command), yet they burn
their full force for as long as the tank lasts. The count misses that burn, bingo never fires and
the tank runs dry in flight (issue 12's 200-draw recovery campaign at dde25dc, rows 270, 368,
388: dry at 180 s, then coasting 15 to 21 m out of the tube).

A cold-gas vehicle measures its tank (pressure and temperature give the mass of gas left). This
module compares that measurement with the count:

* ``d = (tank - reading) - counted``: the propellant gone that the count does not explain. Its
  level is the gauge's constant error (``bias``), so only its *change* since a baseline is
  judged: the mean of ``d`` over the last :data:`~safety.margins.GAUGE_WINDOW_S` against its mean
  over the first window (or the window accepted at the last resume). An increase beyond
  :attr:`PropellantBalance.threshold_kg` (``GAUGE_ALARM_SIGMAS`` standard deviations of that
  difference of two means, plus ``GAUGE_COUNT_MARGIN_KG``) is ``propellant_unaccounted``.
  The count over-counts a commanded thruster that is off, so ``d`` only falls for faults that
  lose thrust: the test is one-sided.
* :attr:`PropellantBalance.rate_kg_s`: the slope of ``d`` (least squares over the last
  ``GAUGE_RATE_WINDOW_S``): the unexplained flow, which the bingo reserve and the recovery's
  certification then budget for, and which a resume accepts into the count.
* :attr:`PropellantBalance.lower_left_kg`: what the tank holds at least, by the gauge (the
  least-squares line through the last window's readings at the latest one, less
  ``GAUGE_LOWER_SIGMAS`` of its error, bias included). The monitor's propellant estimate is the
  smaller of this and the count's.

Independent evidence: the gauge is the plant's measurement (``sim.plant.Plant.tank_reading_kg``),
the count is the monitor's own; neither comes from the MPC.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from . import margins as mg


def gauge_sigmas(value, name: str) -> tuple[float, float]:
    """A tank gauge's stated error ``(bias, noise)``, one standard deviation each as fractions of
    the full tank, checked: two finite numbers >= 0 (``ValueError`` naming ``name`` otherwise)."""
    g = np.asarray(value, dtype=float)
    if g.shape != (2,) or not np.all(np.isfinite(g)) or np.any(g < 0):
        raise ValueError(f"{name}: expected two finite sigmas >= 0 (bias, noise; fractions of the tank), got {value!r}")
    return float(g[0]), float(g[1])


class PropellantBalance:
    """Compare tank gauge readings with the propellant the vehicle counted.

    Args:
        tank_kg: the full tank [kg].
        bias_kg: the gauge's stated constant error, one standard deviation [kg].
        noise_kg: its stated white noise per reading, one standard deviation [kg].
        dt: the period of the readings [s] (the control period).
    """

    def __init__(self, tank_kg: float, bias_kg: float, noise_kg: float, dt: float):
        for name, v in (("tank_kg", tank_kg), ("bias_kg", bias_kg), ("noise_kg", noise_kg), ("dt", dt)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")
        if dt <= 0:
            raise ValueError(f"dt: must be > 0 [s], got {dt!r}")
        self.tank_kg = float(tank_kg)
        self.bias_kg = float(bias_kg)
        self.noise_kg = float(noise_kg)
        self.dt = float(dt)
        self.window = max(1, int(round(mg.GAUGE_WINDOW_S / self.dt)))
        self._recent: deque = deque(maxlen=self.window)  # (t, reading, d)
        self._history: deque = deque(maxlen=max(2, int(round(mg.GAUGE_RATE_WINDOW_S / self.dt))))  # (t, d)
        #: the balance the change is judged from: the mean of ``d`` over the first full window
        #: (or its line's end at the last :meth:`rebaseline`); None until there is one
        self._base_mean: float | None = None
        self.readings = 0
        self._rate: tuple[int, float] | None = None  # (readings, rate) of the last fit

    # ---- input ------------------------------------------------------------------------------------
    def update(self, t: float, reading_kg: float, counted_kg: float) -> None:
        """One gauge reading [kg in the tank] at time ``t`` [s], with the propellant the vehicle
        has counted as used by then [kg]. Non-finite readings are ignored (a gauge dropout)."""
        if not (math.isfinite(reading_kg) and math.isfinite(counted_kg) and math.isfinite(t)):
            return
        d = (self.tank_kg - float(reading_kg)) - float(counted_kg)
        self._recent.append((float(t), float(reading_kg), d))
        self._history.append((float(t), d))
        self.readings += 1
        if self._base_mean is None and len(self._recent) == self.window:
            self._base_mean = float(np.mean([d for _, _, d in self._recent]))

    def rebaseline(self) -> None:
        """Accept what is unaccounted so far (a resume accepted the flow into the count): the
        current window becomes the baseline, and the slope starts over."""
        if self._recent:
            # the balance now (a line's end, as reading_kg: a flow was raising it), not the window's mean
            self._base_mean = _line_end(self._recent, 2) if len(self._recent) >= self.window else None
        last = self._history[-1] if self._history else None
        self._rate = None
        self._history.clear()
        if last is not None:
            self._history.append(last)

    # ---- figures ------------------------------------------------------------------------------------
    @property
    def reading_kg(self) -> float | None:
        """The gauge now [kg]: the least-squares line through the last window's readings at the
        latest one's time (a window's mean would lag a draining tank by half the window: 2.5 g at
        1 N); ``None`` before the first reading."""
        if not self._recent:
            return None
        return _line_end(self._recent, 1)

    @property
    def lower_left_kg(self) -> float | None:
        """What the tank holds at least [kg], by the gauge: :attr:`reading_kg` less
        ``GAUGE_LOWER_SIGMAS`` of its error (the bias, and the line's end-point noise, 2 sigma
        over the root of the window's readings)."""
        r = self.reading_kg
        if r is None:
            return None
        sigma = math.sqrt(self.bias_kg ** 2 + 4.0 * self.noise_kg ** 2 / len(self._recent))
        return float(r - mg.GAUGE_LOWER_SIGMAS * sigma)

    @property
    def threshold_kg(self) -> float:
        """The increase of the unaccounted propellant that raises the alarm [kg]."""
        return float(mg.GAUGE_ALARM_SIGMAS * self.noise_kg * math.sqrt(2.0 / self.window) + mg.GAUGE_COUNT_MARGIN_KG)

    @property
    def unaccounted_kg(self) -> float | None:
        """Propellant gone since the baseline that the count does not explain [kg]; ``None``
        until both the baseline and the current window are full."""
        if self._base_mean is None or len(self._recent) < self.window:
            return None
        return float(np.mean([d for _, _, d in self._recent]) - self._base_mean)

    @property
    def alarm(self) -> bool:
        """The unaccounted propellant grew beyond :attr:`threshold_kg`."""
        u = self.unaccounted_kg
        return u is not None and u > self.threshold_kg

    @property
    def rate_kg_s(self) -> float:
        """The unexplained flow [kg/s], >= 0: the least-squares slope of the unaccounted
        propellant over the last ``GAUGE_RATE_WINDOW_S`` (0 until that window is full: over the
        2 s window alone the slope's noise is ~0.15 N with the default gauge, over 10 s ~0.015 N;
        0 for a falling balance)."""
        if self._rate is not None and self._rate[0] == self.readings:
            return self._rate[1]  # (asked twice a step: the reserve and the figures)
        rate = self._fit_rate()
        self._rate = (self.readings, rate)
        return rate

    def _fit_rate(self) -> float:
        if len(self._history) < self._history.maxlen:
            return 0.0
        a = np.array(self._history)
        tt = a[:, 0] - a[0, 0]
        if float(np.ptp(tt)) <= 0:
            return 0.0
        slope = float(np.polyfit(tt, a[:, 1], 1)[0])
        return max(slope, 0.0)


def _line_end(rows, col: int) -> float:
    """The least-squares line through ``rows[:, col]`` over time ``rows[:, 0]``, at the last
    row's time (the mean with fewer than 3 rows or no time spread)."""
    a = np.array(rows, dtype=float)
    if len(a) < 3 or float(np.ptp(a[:, 0])) <= 0:
        return float(np.mean(a[:, col]))
    _, at_end = np.polyfit(a[:, 0] - a[-1, 0], a[:, col], 1)
    return float(at_end)
