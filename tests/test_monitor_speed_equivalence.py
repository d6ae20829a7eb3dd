"""The monitor's faster paths give the answers of the slower ones they replaced.

* safety.reach solves its LPs with highspy directly (a persistent model per allocation and bounds
  for the per-step deceleration LP) instead of through ``scipy.optimize.linprog``: the optimum,
  and which LPs have none, must be linprog's.
* sim.metrics.sphere_clearance computes the station's signed distance for all bodies at once:
  it must equal ``Station.signed_distance`` minus the vehicle radius.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import linprog

from qpmpc.builders import reference_vehicle
from safety import reach


@pytest.fixture(scope="module")
def vehicle():
    return reference_vehicle()


def _linprog_max(c, A, b, bounds):
    res = linprog(-np.asarray(c, float), A_eq=A, b_eq=b, bounds=bounds, method="highs")
    return None if res.status != 0 else float(-res.fun)


def _health_cases(n, rng, count):
    """Seeded masks: all healthy, failed off, stuck on (with and without others off)."""
    out = [(np.ones(n, bool), np.zeros(n, bool))]
    for k in range(count):
        healthy = rng.random(n) < rng.uniform(0.4, 1.0)
        stuck = np.zeros(n, bool)
        if k % 3 == 0:
            stuck[rng.choice(n, size=rng.integers(1, 3), replace=False)] = True
        out.append((healthy, stuck))
    return out


def _same(a, b, tol=1e-12):
    if a is None or b is None:
        return a is None and b is None
    return abs(a - b) <= tol * max(1.0, abs(b))


def test_deceleration_lp_equals_linprog(vehicle):
    rng = np.random.default_rng(20261223)
    M = vehicle.allocation
    n = M.shape[1]
    n_cases = n_none = n_pos = 0
    for healthy, stuck in _health_cases(n, rng, 60):
        lo, hi = reach.thrust_bounds(vehicle, healthy, stuck)
        dirs = np.vstack([rng.normal(size=(8, 3)), reach._DIRS[rng.choice(len(reach._DIRS), 6, replace=False)],
                          np.eye(3), -np.eye(3)])
        for d in dirs:
            d = d / np.linalg.norm(d)
            new = reach._decel_lp(M, lo, hi, d)
            ref = reach._decel_lp_linprog(M, lo, hi, d)
            assert _same(new, ref), (healthy.tolist(), stuck.tolist(), d.tolist(), new, ref)
            # and the public figure, with its "0 when none or tiny" rule
            a = reach.max_deceleration(vehicle, d, healthy, stuck)
            want = 0.0 if ref is None or ref < reach._EPS_FORCE else ref / vehicle.mass
            assert a == pytest.approx(want, rel=1e-12, abs=1e-15)
            n_cases += 1
            n_none += ref is None
            n_pos += ref is not None and ref > reach._EPS_FORCE
    # the comparison covered LPs without an equilibrium (None), zero and positive optima
    assert n_none > 0 and n_pos > 0 and n_cases - n_none - n_pos > 0


def test_deceleration_lp_is_independent_of_earlier_solves(vehicle):
    """A cold start every time: the same LP gives the same bits whatever was solved before."""
    rng = np.random.default_rng(7)
    M = vehicle.allocation
    lo, hi = reach.thrust_bounds(vehicle, np.r_[np.zeros(2, bool), np.ones(10, bool)])
    d = np.array([0.3, -0.8, 0.52])
    d /= np.linalg.norm(d)
    first = reach._decel_lp(M, lo, hi, d)
    for e in rng.normal(size=(20, 3)):
        reach._decel_lp(M, lo, hi, e / np.linalg.norm(e))
    assert reach._decel_lp(M, lo, hi, d) == first
    assert first == reach._decel_lp_linprog(M, lo, hi, d)


@pytest.mark.parametrize("kind", ["equilibrium", "force_support", "torque_support", "clean_torque"])
def test_capability_lps_equal_linprog(vehicle, kind):
    rng = np.random.default_rng({"equilibrium": 1, "force_support": 2, "torque_support": 3, "clean_torque": 4}[kind])
    M = vehicle.allocation
    n = M.shape[1]
    seen_none = False
    for healthy, stuck in _health_cases(n, rng, 40):
        lo, hi = reach.thrust_bounds(vehicle, healthy, stuck)
        bounds = list(zip(lo, hi))
        for e in reach._AXES:
            if kind == "equilibrium":
                c, A, b = np.zeros(n), M, np.zeros(6)
            elif kind == "force_support":
                c, A, b = e @ M[:3], M[3:], np.zeros(3)
            elif kind == "torque_support":
                c, A, b = e @ M[3:], None, None
            else:
                c, A, b = e @ M[3:], M[:3], np.zeros(3)
            new = reach._lp_max(c, A, b, bounds)
            ref = _linprog_max(c, A, b, bounds)
            assert _same(new, ref), (kind, healthy.tolist(), stuck.tolist(), e.tolist(), new, ref)
            seen_none |= ref is None
    if kind in ("equilibrium", "force_support"):  # some stuck-on wrench cannot be cancelled
        assert seen_none


def test_lp_without_optimum_is_none_as_with_linprog():
    # unbounded: max z0 with z0 free
    assert reach._lp_max(np.array([1.0]), None, None, [(None, None)]) is None
    assert _linprog_max(np.array([1.0]), None, None, [(None, None)]) is None
    # infeasible: z0 + z1 = 3 with both in [0, 1]
    A, b = np.array([[1.0, 1.0]]), np.array([3.0])
    assert reach._lp_max(np.ones(2), A, b, [(0, 1), (0, 1)]) is None
    assert _linprog_max(np.ones(2), A, b, [(0, 1), (0, 1)]) is None
    # and a feasible one for contrast
    assert reach._lp_max(np.ones(2), np.array([[1.0, 1.0]]), np.array([1.5]), [(0, 1), (0, 1)]) == pytest.approx(1.5)


def test_capability_equals_the_linprog_one(monkeypatch):
    """The whole capability table (about 80 LPs per health) as linprog computed it."""
    rng = np.random.default_rng(11)
    n = 12
    cases = _health_cases(n, rng, 6)
    v_new = reference_vehicle()
    new = [reach.capability(v_new, h, s) for h, s in cases]
    v_ref = reference_vehicle()  # another object: its own cache entries
    monkeypatch.setattr(reach, "_decel_lp", reach._decel_lp_linprog)
    monkeypatch.setattr(reach, "_lp_max", _linprog_max)
    ref = [reach.capability(v_ref, h, s) for h, s in cases]
    for a, b in zip(new, ref):
        assert a.equilibrium == b.equilibrium
        assert a.torque_axes == b.torque_axes and a.clean_torque_axes == b.clean_torque_axes
        for f in ("accel", "force_support", "clean_torque", "torque_support"):
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-12, atol=1e-15, err_msg=f)
        assert a.alpha == pytest.approx(b.alpha, rel=1e-12, abs=1e-15)
    assert any(not c.equilibrium for c in new) and any(c.equilibrium for c in new)


def test_safety_reach_says_what_is_missing_without_highspy():
    code = "import sys; sys.modules['highspy'] = None; import safety.reach"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode != 0
    assert "ImportError" in p.stderr and "highspy" in p.stderr and "pip install" in p.stderr
