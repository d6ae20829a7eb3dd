"""What each flight of a campaign flies: its draw (fault, initial-state, model and navigation errors).

Two ways to draw (``docs/campaign.md``):

* **No dispersions file** (today's campaign): :func:`draw_fault`, flight ``i`` of seed ``S`` from
  ``numpy.random.default_rng([S, i])``: two in three flights get 1 to 4 thrusters stuck off, the
  others 1 or 2 stuck on, at an onset uniform in ``[ONSET_MIN_S, ONSET_MAX_S]`` (0.1 s steps);
  nothing else is dispersed. A pure function of ``(S, i)``.
* **A dispersions file** (:class:`Dispersions`, YAML, validated with pydantic): fault classes
  (kind, thruster count, thrust scale) with weights, the onset, initial position, velocity and
  attitude errors, plant mass and inertia versus the model, and navigation noise and bias, each
  with its distribution. With ``sampling: latin-hypercube`` (the default) the fault classes are
  *stratified* (each class gets its weight's share of the flights, and at least one when there
  are as many flights as classes) and the continuous variables come from one Latin hypercube
  over the campaign (``scipy.stats.qmc.LatinHypercube``), so the draws are a pure function of
  ``(S, runs, i)``; with ``sampling: random`` each flight draws alone, a pure function of
  ``(S, i)``.

Either way a flight's draw is a :class:`FlightDraw` of concrete values. Its non-fault part is
written to a small *draw file* (:func:`write_draw_file`, read back by ``qpmpc run --draw FILE``
through :func:`read_draw_file`), so that the row's ``qpmpc run`` command reproduces the flight.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

ONSET_MIN_S = 5.0
ONSET_MAX_S = 60.0
AFTER_ONSET_S = 45.0

#: physical ranges of every dispersed value (the support of a distribution must lie inside)
RANGES = {
    "onset_s": (0.0, 1.0e4),
    "after_onset_s": (1.0e-3, 1.0e4),
    "settle_s": (0.0, 1.0e4),
    "scale": (0.0, 10.0),
    "position_m": (-1.0, 1.0),
    "velocity_mps": (-0.1, 0.1),
    "attitude_rad": (-0.5, 0.5),
    "rate_radps": (-0.05, 0.05),
    "mass_scale": (0.5, 2.0),
    "inertia_scale": (0.5, 2.0),
    "noise.position_m": (0.0, 0.5),
    "noise.velocity_mps": (0.0, 0.05),
    "noise.attitude_rad": (0.0, 0.2),
    "noise.rate_radps": (0.0, 0.05),
}
MAX_CLASSES = 64
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,63}\Z")

#: the Latin hypercube's dimensions, fixed whatever the file disperses (adding one dispersion
#: never reshuffles another's values)
DIM = {"onset": 0, "count": 1, "scale": 2, "position": 3, "velocity": 6, "attitude": 9, "mass": 12,
       "inertia": 13, "noise": 14, "bias": 18}
N_DIM = 30
NAV_KEYS = ("position_m", "velocity_mps", "attitude_rad", "rate_radps")


# --------------------------------------------------------------------------------------------
# The legacy fault-only draw (no dispersions file)
# --------------------------------------------------------------------------------------------

def draw_fault(seed: int, i: int, n_thrusters: int) -> dict:
    """Today's fault draw of flight ``i``: ``{"thrusters", "kind", "onset"}`` (see the module doc)."""
    rng = np.random.default_rng([seed, i])
    if rng.uniform() < 2.0 / 3.0:
        kind, k = "off", int(rng.integers(1, 5))
    else:
        kind, k = "on", int(rng.integers(1, 3))
    thr = sorted(int(j) for j in rng.choice(n_thrusters, size=k, replace=False))
    onset = float(np.round(rng.uniform(ONSET_MIN_S, ONSET_MAX_S), 1))
    return {"thrusters": thr, "kind": kind, "onset": onset}


# --------------------------------------------------------------------------------------------
# One flight's concrete draw
# --------------------------------------------------------------------------------------------

def _zeros(n):
    return field(default_factory=lambda: (0.0,) * n)


@dataclass(frozen=True)
class FlightDraw:
    """The concrete values one flight flies (shared by its monitor-on and monitor-off rows).

    ``kind`` is ``none`` (no fault), ``off``, ``on`` or ``scale`` (the thrusters' force times
    ``scale``). Initial errors are added to the first inspection point's state (position and
    velocity in S, attitude as a body-frame rotation vector). ``mass_scale``/``inertia_scale``
    are the plant's over the model's. Navigation: white noise sigmas ``nav_noise`` (position m,
    velocity m/s, attitude rad, rate rad/s) and the constant ``nav_bias`` (the same four, three
    components each) on the state the controller and the monitor see, drawn from ``nav_seed``.
    """

    flight: int
    fault_class: str
    kind: str
    thrusters: tuple[int, ...]
    onset_s: float
    max_time_s: float
    scale: float | None = None
    #: a monitor-on flight latched and not yet held at rest at max_time_s flies on up to this long [s]
    settle_s: float = 0.0
    position_m: tuple[float, ...] = _zeros(3)
    velocity_mps: tuple[float, ...] = _zeros(3)
    attitude_rad: tuple[float, ...] = _zeros(3)
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    nav_noise: tuple[float, ...] = _zeros(4)
    nav_bias: tuple[float, ...] = _zeros(12)
    nav_seed: int = 0

    @property
    def dispersed(self) -> bool:
        """Whether anything besides the fault differs from a nominal flight (then a draw file is needed)."""
        return (any(self.position_m) or any(self.velocity_mps) or any(self.attitude_rad) or self.mass_scale != 1.0
                or self.inertia_scale != 1.0 or any(self.nav_noise) or any(self.nav_bias))

    def flight_kwargs(self) -> dict:
        """The :class:`sim.flight.FlightConfig` fields of the dispersions (not the fault)."""
        return {"x0_offset": tuple(self.position_m) + tuple(self.velocity_mps) + tuple(self.attitude_rad),
                "mass_scale": float(self.mass_scale), "inertia_scale": float(self.inertia_scale),
                "nav_noise": tuple(self.nav_noise), "nav_bias": tuple(self.nav_bias), "nav_seed": int(self.nav_seed)}

    def draw_document(self) -> dict:
        """The draw file's content (:func:`write_draw_file`)."""
        b = [float(v) for v in self.nav_bias]
        return {
            "initial": {"position_m": [float(v) for v in self.position_m],
                        "velocity_mps": [float(v) for v in self.velocity_mps],
                        "attitude_rad": [float(v) for v in self.attitude_rad]},
            "model": {"mass_scale": float(self.mass_scale), "inertia_scale": float(self.inertia_scale)},
            "navigation": {"noise": {k: float(v) for k, v in zip(NAV_KEYS, self.nav_noise)},
                           "bias": {k: b[3 * j:3 * j + 3] for j, k in enumerate(NAV_KEYS)},
                           "seed": int(self.nav_seed)},
        }

    def columns(self) -> dict:
        """The draw's columns in ``campaign.csv``."""
        out = {"fault_class": self.fault_class, "thrusters": " ".join(map(str, self.thrusters)),
               "onset_s": self.onset_s, "kind": self.kind, "fail_scale": self.scale,
               "max_time_s": self.max_time_s}
        for name, vec in (("dr", self.position_m), ("dv", self.velocity_mps), ("dtheta", self.attitude_rad)):
            for ax, v in zip("xyz", vec):
                out[f"{name}_{ax}"] = float(v)
        out["mass_scale"] = float(self.mass_scale)
        out["inertia_scale"] = float(self.inertia_scale)
        for k, v in zip(NAV_KEYS, self.nav_noise):
            out[f"nav_sigma_{k}"] = float(v)
        for j, k in enumerate(NAV_KEYS):
            for a, ax in enumerate("xyz"):
                out[f"nav_bias_{k}_{ax}"] = float(self.nav_bias[3 * j + a])
        out["nav_seed"] = int(self.nav_seed)
        return out


def draw_columns() -> list[str]:
    """Column names of :meth:`FlightDraw.columns`, in order."""
    return list(FlightDraw(0, "x", "none", (), 0.0, 1.0).columns())


# --------------------------------------------------------------------------------------------
# The dispersions file (pydantic v2)
# --------------------------------------------------------------------------------------------

class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class Fixed(_Strict):
    dist: Literal["fixed"]
    value: float

    def support(self):
        return self.value, self.value

    def ppf(self, u):
        return np.full_like(np.asarray(u, dtype=float), self.value)


class Uniform(_Strict):
    dist: Literal["uniform"]
    low: float
    high: float

    @model_validator(mode="after")
    def _order(self):
        if self.high < self.low:
            raise ValueError(f"high ({self.high:g}) must be >= low ({self.low:g})")
        return self

    def support(self):
        return self.low, self.high

    def ppf(self, u):
        return self.low + (self.high - self.low) * np.asarray(u, dtype=float)


class Normal(_Strict):
    """A normal distribution truncated at ``mean +- truncate * sigma``."""

    dist: Literal["normal"]
    mean: float = 0.0
    sigma: float = Field(ge=0.0)
    truncate: float = Field(default=3.0, gt=0.0, le=10.0)

    def support(self):
        return self.mean - self.truncate * self.sigma, self.mean + self.truncate * self.sigma

    def ppf(self, u):
        u = np.asarray(u, dtype=float)
        if self.sigma == 0.0:
            return np.full_like(u, self.mean)
        from scipy.stats import truncnorm

        return truncnorm.ppf(u, -self.truncate, self.truncate, loc=self.mean, scale=self.sigma)


def _number_is_fixed(v):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return {"dist": "fixed", "value": float(v)}
    return v


Dist = Annotated[Fixed | Uniform | Normal, Field(discriminator="dist"), BeforeValidator(_number_is_fixed)]


def _fixed(v: float) -> Fixed:
    return Fixed(dist="fixed", value=v)


def _in_range(d, key: str, what: str = ""):
    lo, hi = RANGES[key]
    a, b = d.support()
    if a < lo or b > hi:
        raise ValueError(f"{what + ': ' if what else ''}the distribution reaches [{a:g}, {b:g}], "
                         f"outside the accepted [{lo:g}, {hi:g}]")
    return d


def _ranged(key: str, default: float):
    """A distribution whose support must lie within ``RANGES[key]``."""
    return Annotated[Dist, AfterValidator(lambda d: _in_range(d, key))], Field(default_factory=lambda: _fixed(default))


def _count_pair(v):
    return [v, v] if isinstance(v, int) and not isinstance(v, bool) else v


class FaultClass(_Strict):
    name: str
    kind: Literal["none", "off", "on", "scale"]
    count: Annotated[list[int], Field(min_length=2, max_length=2), BeforeValidator(_count_pair)] | None = None
    scale: Annotated[Dist, AfterValidator(lambda d: _in_range(d, "scale"))] | None = None
    weight: float = Field(default=1.0, gt=0.0)

    @model_validator(mode="after")
    def _check(self):
        if not _NAME.match(self.name):
            raise ValueError(f"name {self.name!r}: letters, digits, '.', '_', '+', '-' only, up to 64 characters")
        if self.kind == "none":
            if self.count is not None or self.scale is not None:
                raise ValueError("a class of kind none has no count or scale")
            return self
        if self.count is None:
            raise ValueError(f"a class of kind {self.kind} needs count (a number of thrusters, or [low, high])")
        lo, hi = self.counts
        if lo < 1 or hi < lo:
            raise ValueError(f"count must be >= 1 and low <= high, got {self.count}")
        if self.kind == "scale":
            if self.scale is None:
                raise ValueError("a class of kind scale needs scale (the factor of the thrusters' force)")
        elif self.scale is not None:
            raise ValueError(f"scale is only for kind scale, not {self.kind}")
        return self

    @property
    def counts(self) -> tuple[int, int]:
        if self.count is None:
            return 0, 0
        return self.count[0], self.count[1]


def _default_classes():
    return (FaultClass(name="stuck-off", kind="off", count=[1, 4], weight=2.0),
            FaultClass(name="stuck-on", kind="on", count=[1, 2], weight=1.0))


class Faults(_Strict):
    classes: list[FaultClass] = Field(default_factory=lambda: list(_default_classes()), min_length=1, max_length=MAX_CLASSES)
    onset_s: Annotated[Dist, AfterValidator(lambda d: _in_range(d, "onset_s"))] = Field(
        default_factory=lambda: Uniform(dist="uniform", low=ONSET_MIN_S, high=ONSET_MAX_S))
    after_onset_s: float = Field(default=AFTER_ONSET_S, ge=RANGES["after_onset_s"][0], le=RANGES["after_onset_s"][1])
    #: a flight the monitor has latched that is not yet held at rest at the window's end flies on,
    #: up to this long [s], until the hold has kept it at rest (``qpmpc run --settle``; 0: none)
    settle_s: float = Field(default=0.0, ge=RANGES["settle_s"][0], le=RANGES["settle_s"][1])

    @model_validator(mode="after")
    def _check(self):
        names = [c.name for c in self.classes]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"class name {dup[0]!r} is used more than once")
        return self


_POS, _POS_D = _ranged("position_m", 0.0)
_VEL, _VEL_D = _ranged("velocity_mps", 0.0)
_ATT, _ATT_D = _ranged("attitude_rad", 0.0)
_RATE, _RATE_D = _ranged("rate_radps", 0.0)


class Initial(_Strict):
    position_m: _POS = _POS_D
    velocity_mps: _VEL = _VEL_D
    attitude_rad: _ATT = _ATT_D


_MASS, _MASS_D = _ranged("mass_scale", 1.0)
_INER, _INER_D = _ranged("inertia_scale", 1.0)


class Model(_Strict):
    mass_scale: _MASS = _MASS_D
    inertia_scale: _INER = _INER_D


class Bias(_Strict):
    """Per-flight constant navigation bias, drawn per axis."""

    position_m: _POS = _POS_D
    velocity_mps: _VEL = _VEL_D
    attitude_rad: _ATT = _ATT_D
    rate_radps: _RATE = _RATE_D


_NP, _NP_D = _ranged("noise.position_m", 0.0)
_NV, _NV_D = _ranged("noise.velocity_mps", 0.0)
_NA, _NA_D = _ranged("noise.attitude_rad", 0.0)
_NR, _NR_D = _ranged("noise.rate_radps", 0.0)


class Noise(_Strict):
    """Per-flight white-noise sigmas (each drawn once per flight)."""

    position_m: _NP = _NP_D
    velocity_mps: _NV = _NV_D
    attitude_rad: _NA = _NA_D
    rate_radps: _NR = _NR_D


class Navigation(_Strict):
    noise: Noise = Field(default_factory=Noise)
    bias: Bias = Field(default_factory=Bias)


class Dispersions(_Strict):
    """The dispersions file (``qpmpc campaign --dispersions FILE``; ``docs/campaign.md``)."""

    sampling: Literal["latin-hypercube", "random"] = "latin-hypercube"
    faults: Faults = Field(default_factory=Faults)
    initial: Initial = Field(default_factory=Initial)
    model: Model = Field(default_factory=Model)
    navigation: Navigation = Field(default_factory=Navigation)


_TAGS = {"fixed", "uniform", "normal", "function-before", "function-after"}


def _loc(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in _TAGS or "[" in str(part) or part in ("int", "float", "str", "bool"):
            continue
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _message(err: dict) -> str:
    msg = err.get("msg", "invalid")
    typ = err.get("type", "")
    msg = msg.removeprefix("Value error, ")
    if typ == "extra_forbidden":
        return "unknown key"
    if typ == "missing":
        return "missing (required)"
    if typ == "union_tag_invalid":
        return "dist must be one of fixed, uniform, normal (or give a plain number)"
    if typ == "union_tag_not_found":
        return "a distribution needs dist: fixed | uniform | normal (or give a plain number)"
    inp = err.get("input")
    if typ.endswith("_type") and not isinstance(inp, (dict, list)):
        return f"{msg}, got {inp!r}"[:200]
    return msg


def problems_of(exc: ValidationError, file: str):
    """:class:`sim.files.Problem` per pydantic error (the contract's error line)."""
    from sim.files import Problem

    seen, out = set(), []
    for e in exc.errors(include_url=False):
        p = Problem(file, _loc(e.get("loc", ())), _message(e))
        if (p.field, p.message) not in seen:
            seen.add((p.field, p.message))
            out.append(p)
    return out


def load_dispersions(path) -> Dispersions:
    """Read and validate a dispersions file (:class:`sim.files.InputError` when invalid)."""
    from sim.files import InputError, read_yaml

    doc = read_yaml(path)
    try:
        return Dispersions.model_validate(doc)
    except ValidationError as exc:
        raise InputError(problems_of(exc, os.fspath(path))) from None


def check_against_vehicle(spec: Dispersions, n_thrusters: int, file: str) -> None:
    """InputError if a class asks for more thrusters than the vehicle has."""
    from sim.files import InputError, Problem

    bad = [Problem(file, f"faults.classes[{i}].count",
                   f"{c.counts[1]} thrusters asked, the vehicle has {n_thrusters}")
           for i, c in enumerate(spec.faults.classes) if c.counts[1] > n_thrusters]
    if bad:
        raise InputError(bad)


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------

def stratified_counts(weights, runs: int) -> list[int]:
    """Flights per class: proportional to the weights (largest remainder), at least one per class
    when ``runs >= len(weights)``."""
    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    k = len(w)
    if runs >= k:
        base = np.ones(k, dtype=int)
        quota = w * (runs - k)
    else:
        base = np.zeros(k, dtype=int)
        quota = w * runs
    n = base + np.floor(quota).astype(int)
    rem = quota - np.floor(quota)
    for j in np.argsort(-rem, kind="stable")[: runs - int(n.sum())]:
        n[j] += 1
    return n.tolist()


class Sampler:
    """The draws of one campaign: ``sampler.draw(i)`` for flight ``i`` (a pure function of the
    seed, the number of flights, the dispersions and ``i``)."""

    def __init__(self, spec: Dispersions | None, seed: int, runs: int, n_thrusters: int):
        self.spec, self.seed, self.runs, self.n = spec, int(seed), int(runs), int(n_thrusters)
        self._u = None
        self._classes = None
        if spec is not None and spec.sampling == "latin-hypercube":
            from scipy.stats import qmc

            self._u = qmc.LatinHypercube(d=N_DIM, rng=np.random.default_rng([self.seed, 0x1A7])).random(self.runs)
            counts = stratified_counts([c.weight for c in spec.faults.classes], self.runs)
            labels = np.repeat(np.arange(len(counts)), counts)
            self._classes = np.random.default_rng([self.seed, 0xC1A5]).permutation(labels)

    def draw(self, i: int) -> FlightDraw:
        if not 0 <= i < self.runs:
            raise IndexError(f"flight {i} is not in 0 .. {self.runs - 1}")
        if self.spec is None:
            f = draw_fault(self.seed, i, self.n)
            return FlightDraw(i, f"{f['kind']}-{len(f['thrusters'])}", f["kind"], tuple(f["thrusters"]), f["onset"],
                              f["onset"] + AFTER_ONSET_S)
        spec = self.spec
        classes = spec.faults.classes
        if self._u is not None:
            u = self._u[i]
            c = classes[int(self._classes[i])]
        else:
            u = np.random.default_rng([self.seed, i, 1]).random(N_DIM)
            w = np.array([k.weight for k in classes], dtype=float)
            cum = np.cumsum(w / w.sum())
            c = classes[min(int(np.searchsorted(cum, np.random.default_rng([self.seed, i, 2]).random(), side="right")),
                            len(classes) - 1)]
        onset = float(spec.faults.onset_s.ppf(u[DIM["onset"]]))
        thr, scale = (), None
        if c.kind != "none":
            lo, hi = c.counts
            k = min(hi, lo + math.floor(u[DIM["count"]] * (hi - lo + 1)))
            thr = tuple(sorted(int(j) for j in np.random.default_rng([self.seed, i, 3]).choice(self.n, size=k, replace=False)))
            if c.kind == "scale":
                scale = float(c.scale.ppf(u[DIM["scale"]]))

        def vec(dist, d0, m):
            return tuple(float(v) for v in dist.ppf(u[d0:d0 + m]))

        nav = spec.navigation
        noise = tuple(float(getattr(nav.noise, k).ppf(u[DIM["noise"] + j])) for j, k in enumerate(NAV_KEYS))
        bias = sum((vec(getattr(nav.bias, k), DIM["bias"] + 3 * j, 3) for j, k in enumerate(NAV_KEYS)), ())
        nav_seed = int(np.random.SeedSequence([self.seed, i, 4]).generate_state(1)[0])
        return FlightDraw(
            flight=i, fault_class=c.name, kind=c.kind, thrusters=thr, onset_s=onset,
            max_time_s=onset + spec.faults.after_onset_s, scale=scale, settle_s=float(spec.faults.settle_s),
            position_m=vec(spec.initial.position_m, DIM["position"], 3),
            velocity_mps=vec(spec.initial.velocity_mps, DIM["velocity"], 3),
            attitude_rad=vec(spec.initial.attitude_rad, DIM["attitude"], 3),
            mass_scale=float(spec.model.mass_scale.ppf(u[DIM["mass"]])),
            inertia_scale=float(spec.model.inertia_scale.ppf(u[DIM["inertia"]])),
            nav_noise=noise, nav_bias=bias, nav_seed=nav_seed)


# --------------------------------------------------------------------------------------------
# One flight's draw file (``qpmpc run --draw FILE``)
# --------------------------------------------------------------------------------------------

def _values_in(key: str):
    lo, hi = RANGES[key]

    def check(v):
        for x in (v if isinstance(v, list) else [v]):
            if not lo <= x <= hi:
                raise ValueError(f"{x:g} is outside the accepted [{lo:g}, {hi:g}]")
        return v
    return AfterValidator(check)


def _v3(key: str):
    return Annotated[list[float], Field(min_length=3, max_length=3), _values_in(key)]


def _num(key: str):
    return Annotated[float, _values_in(key)]


def _zero3():
    return Field(default_factory=lambda: [0.0, 0.0, 0.0])


class _DrawInitial(_Strict):
    position_m: _v3("position_m") = _zero3()
    velocity_mps: _v3("velocity_mps") = _zero3()
    attitude_rad: _v3("attitude_rad") = _zero3()


class _DrawModel(_Strict):
    mass_scale: _num("mass_scale") = 1.0
    inertia_scale: _num("inertia_scale") = 1.0


class _DrawNoise(_Strict):
    position_m: _num("noise.position_m") = 0.0
    velocity_mps: _num("noise.velocity_mps") = 0.0
    attitude_rad: _num("noise.attitude_rad") = 0.0
    rate_radps: _num("noise.rate_radps") = 0.0


class _DrawBias(_Strict):
    position_m: _v3("position_m") = _zero3()
    velocity_mps: _v3("velocity_mps") = _zero3()
    attitude_rad: _v3("attitude_rad") = _zero3()
    rate_radps: _v3("rate_radps") = _zero3()


class _DrawNav(_Strict):
    noise: _DrawNoise = Field(default_factory=_DrawNoise)
    bias: _DrawBias = Field(default_factory=_DrawBias)
    seed: int = Field(default=0, ge=0, lt=2 ** 63)


class DrawFile(_Strict):
    """One flight's dispersions, concrete values (written by the campaign, read by ``run --draw``)."""

    initial: _DrawInitial = Field(default_factory=_DrawInitial)
    model: _DrawModel = Field(default_factory=_DrawModel)
    navigation: _DrawNav = Field(default_factory=_DrawNav)


def write_draw_file(draw: FlightDraw, path) -> None:
    """Write ``draw``'s dispersions (exact: floats round-trip) for ``qpmpc run --draw``."""
    import yaml

    text = (f"# qpmpc campaign: the dispersions of flight {draw.flight} (read by `qpmpc run --draw`;\n"
            "# the fault is on the command line). See docs/campaign.md.\n")
    text += yaml.safe_dump(draw.draw_document(), sort_keys=False, default_flow_style=None)
    tmp = f"{os.fspath(path)}.tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def read_draw_file(path) -> dict:
    """The :class:`sim.flight.FlightConfig` fields of a draw file (InputError when invalid)."""
    from sim.files import InputError, read_yaml

    doc = read_yaml(path)
    try:
        d = DrawFile.model_validate(doc)
    except ValidationError as exc:
        raise InputError(problems_of(exc, os.fspath(path))) from None
    nav = d.navigation
    return {"x0_offset": tuple(d.initial.position_m) + tuple(d.initial.velocity_mps) + tuple(d.initial.attitude_rad),
            "mass_scale": d.model.mass_scale, "inertia_scale": d.model.inertia_scale,
            "nav_noise": tuple(getattr(nav.noise, k) for k in NAV_KEYS),
            "nav_bias": sum((tuple(getattr(nav.bias, k)) for k in NAV_KEYS), ()),
            "nav_seed": nav.seed}


def spec_document(spec: Dispersions | None):
    """A JSON-able copy of the dispersions (stored in the campaign's setup, compared on resume)."""
    return None if spec is None else spec.model_dump(mode="json")


__all__ = ["AFTER_ONSET_S", "ONSET_MAX_S", "ONSET_MIN_S", "Dispersions", "FlightDraw", "Sampler",
           "check_against_vehicle", "draw_columns", "draw_fault", "load_dispersions", "read_draw_file",
           "spec_document", "stratified_counts", "write_draw_file"]
