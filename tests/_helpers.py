"""Helpers shared by the tests (plain functions; fixtures live in conftest.py)."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]


def shared_reference(name: str) -> Path:
    """A file of ``shared/reference/``: beside the checkout (as CI lays it out), else /work/shared."""
    for root in (REPO.parent / "shared", Path("/work/shared")):
        p = root / "reference" / name
        if p.exists():
            return p
    return REPO.parent / "shared" / "reference" / name


class _NoAliases(yaml.SafeDumper):
    def ignore_aliases(self, data):
        return True


def write_yaml(tmp_path: Path, doc, name: str) -> Path:
    """Write ``doc`` (a YAML string, or data dumped without anchors) to ``tmp_path / name``."""
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else yaml.dump(doc, Dumper=_NoAliases, sort_keys=False))
    return p


class RaisingSolve:
    """Stands in for OSQP's extension object (``OSQP._solver``): everything forwarded, except
    that ``solve()`` raises ``RuntimeError(message)``."""

    def __init__(self, raw, message: str):
        self._raw, self._message = raw, message

    def solve(self, *a, **k):
        raise RuntimeError(self._message)

    def __getattr__(self, name):
        return getattr(self._raw, name)


IDENT = np.array([0.0, 0.0, 0.0, 1.0])


def ball_mission(vehicle, points, *, name: str, mode=None, r_in: float = 0.5, limits=(0.2, 0.1)):
    """A mission around one sphere of radius 1 m at the origin (keep-out radius 1.4 m), flying
    ``points``, each ``(t, t_l, r)``, at identity attitude with keep-in radius ``r_in``
    (``mode``: linger unless given). The short closed loops of the MPC tests fly it."""
    from qpmpc.mission import InspectionPoint, Limits, Mission, Mode
    from qpmpc.station import Body, Ellipsoid, Sphere, Station

    ball = Body("ball", Sphere(1.0), np.zeros(3), IDENT, Ellipsoid(np.zeros(3), [1.4, 1.4, 1.4], IDENT))
    pts = tuple(InspectionPoint(t, t_l, list(r), IDENT, r_in) for t, t_l, r in points)
    return Mission(name, Mode.LINGER if mode is None else mode, pts, Station("ball", (ball,)), vehicle, Limits(*limits))


def hold_off(ctrl, j: int) -> None:
    """Make the controller's identification hold thruster ``j`` stuck off, as if its residuals
    had shown it (the controller plans with what the identification holds, so setting the
    controller's mask alone would be taken back at its next residual)."""
    ident = ctrl.estimator.identifier
    ident.held = tuple(sorted(set(ident.held) | {int(j)}))
    ctrl.estimator.failed[j] = True
    ctrl.inferred_failed[j] = True
    ctrl.health[j] = False
    ctrl._refresh_bounds()


def sigint_as_terminal() -> None:
    """``preexec_fn`` of a child that a test interrupts with SIGINT: SIGINT back at its default.
    A shell runs a background job (``.ci/run &``, ``nohup ... &``) with SIGINT ignored, its
    children inherit that, and Python then never turns SIGINT into ``KeyboardInterrupt``: the
    child flies on and the test fails. A terminal's Ctrl-C, which the tests mean, reaches a
    process that has the default."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def signed_distances(ell, P):
    """``(M, E)``: the exact signed distance [m] of points ``P`` from each ellipsoid of the
    EllipsoidSet ``ell`` (negative inside), from qpmpc.geometry.nearest_boundary_points."""
    from qpmpc.geometry import nearest_boundary_points

    P = np.asarray(P, dtype=float).reshape(-1, 3)
    out = np.empty((len(P), len(ell)))
    for j in range(len(ell)):
        idx = np.full(len(P), j)
        ps, _, inside = nearest_boundary_points(P, ell.centers[idx], ell.rotations[idx], ell.semi_axes[idx])
        d = np.linalg.norm(P - ps, axis=1)
        out[:, j] = np.where(inside, -d, d)
    return out


def load_benchmark(name: str):
    """The module ``benchmarks/<name>.py`` (the benchmarks are scripts, not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
