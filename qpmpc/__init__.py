"""qpmpc: sequentially linearized MPC for free-flying inspectors (embeddable: numpy, scipy, osqp).

Imports neither ``safety``, ``sim``, MuJoCo nor FCL. The data types and the builders load with the
package; the controllers (``LingerMPC``, ``FlybyMPC``, their settings, ``ControlOutput``) load on
first use, so ``import qpmpc`` stays light for code that only describes missions.

>>> import qpmpc
>>> mission = qpmpc.simple_mission()
>>> ctrl = qpmpc.LingerMPC(mission, control_rate_hz=10.0, settings=qpmpc.MPCSettings(horizon=20))
>>> out = ctrl.step(qpmpc.initial_state(mission), 0.0)      # out.u: thruster forces [N]
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from .builders import (
    initial_state, make_body, make_mission, make_point, make_station, reference_vehicle, simple_mission, simple_station,
)
from .errors import InvalidArgumentError, InvalidModelError, QpmpcError, ShapeError, SolverError
from .mission import InspectionPoint, Limits, Mission, Mode
from .plan import Plan, SolveResult, SolveStatus, StepInfo
from .station import Body, Box, Capsule, Cylinder, Ellipsoid, Sphere, Station
from .vehicle import Camera, Thruster, Vehicle

if TYPE_CHECKING:  # the lazy names below, for type checkers and IDEs
    from .dynamics import Dynamics, RigidBodyModel
    from .flyby import FlybyMPC, FlybySettings
    from .mpc import ControlOutput, LingerMPC, MPCSettings, SequentialMPC
    from .constraints.pointing import PointingCone
    from .qp import QPRecord

__version__ = "0.1.0"

#: public name -> module that defines it, imported on first access
_LAZY = {
    "LingerMPC": ".mpc",
    "MPCSettings": ".mpc",
    "ControlOutput": ".mpc",
    "SequentialMPC": ".mpc",
    "FlybyMPC": ".flyby",
    "FlybySettings": ".flyby",
    "Dynamics": ".dynamics",
    "RigidBodyModel": ".dynamics",
    "QPRecord": ".qp",
    "PointingCone": ".constraints.pointing",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'qpmpc' has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value  # later lookups skip this hook
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    # controllers (lazy)
    "ControlOutput", "FlybyMPC", "FlybySettings", "LingerMPC", "MPCSettings", "PointingCone", "SequentialMPC",
    # model and QP record (lazy)
    "Dynamics", "QPRecord", "RigidBodyModel",
    # mission types
    "Body", "Box", "Camera", "Capsule", "Cylinder", "Ellipsoid", "InspectionPoint", "Limits", "Mission", "Mode", "Sphere",
    "Station", "Thruster", "Vehicle",
    # plans and results
    "Plan", "SolveResult", "SolveStatus", "StepInfo",
    # builders
    "initial_state", "make_body", "make_mission", "make_point", "make_station", "reference_vehicle",
    "simple_mission", "simple_station",
    # errors
    "InvalidArgumentError", "InvalidModelError", "QpmpcError", "ShapeError", "SolverError",
]
