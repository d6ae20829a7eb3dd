"""Shared fixtures: the reference mission (missions/gateway.yaml through sim.files), the built-in
vehicle, and a small inline mission (two bodies, three points) for fast closed loops."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
REFERENCE_MISSION = REPO / "missions" / "gateway.yaml"


@pytest.fixture(scope="session")
def reference_mission():
    from sim.files import load_mission

    return load_mission(REFERENCE_MISSION)


@pytest.fixture(scope="session")
def ref_vehicle():
    from sim.files import load_vehicle

    return load_vehicle("default")


def _small_mission(vehicle):
    from qpmpc import Body, Cylinder, Ellipsoid, InspectionPoint, Limits, Mission, Mode, Sphere, Station

    ident = np.array([0.0, 0.0, 0.0, 1.0])
    # a cylinder (axis z) with an explicit keep-out that encloses it grown by the vehicle radius
    # (corner (1.3, 1.8): (1.3/1.9)^2 + (1.8/2.6)^2 < 1), and a sphere. The first leg's straight
    # line passes 1.94 m from the drum's axis, inside the keep-out plus its 0.1 m margin (2.0 m):
    # the keep-out rows bind and the plan bends ~0.06 m off the line, inside the 1 m tube.
    cyl = Body("drum", Cylinder(1.0, 3.0), np.zeros(3), ident, Ellipsoid(np.zeros(3), [1.9, 1.9, 2.6], ident))
    c2 = np.array([1.0, 3.8, 0.0])
    sph = Body("ball", Sphere(0.4), c2, ident, Ellipsoid(c2, [0.75, 0.75, 0.75], ident))
    station = Station("small", (cyl, sph))
    qz = np.array([0.0, 0.0, np.sin(np.pi / 8), np.cos(np.pi / 8)])
    pts = (InspectionPoint(0.0, 0.0, [2.6, 0.0, 0.0], ident, 1.0),
           InspectionPoint(30.0, 2.0, [0.0, 2.9, 0.0], qz, 1.0),
           InspectionPoint(55.0, 2.0, [-2.9, 2.9, 0.5], qz, 0.8))
    return Mission("small-inline", Mode.LINGER, pts, station, vehicle, Limits(0.25, 0.12))


@pytest.fixture(scope="session")
def small_mission(ref_vehicle):
    return _small_mission(ref_vehicle)


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)
