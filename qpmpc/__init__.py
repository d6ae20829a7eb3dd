"""qpmpc: sequentially linearized MPC for free-flying inspectors (embeddable: numpy, scipy, osqp).

Imports neither ``safety``, ``sim``, MuJoCo nor FCL.
"""

from .errors import InvalidModelError, QpmpcError, ShapeError, SolverError
from .mission import InspectionPoint, Limits, Mission, Mode
from .plan import Plan, SolveResult, SolveStatus, StepInfo
from .station import Body, Box, Capsule, Cylinder, Ellipsoid, Sphere, Station
from .vehicle import Thruster, Vehicle

__version__ = "0.1.0"

__all__ = [
    "Body", "Box", "Capsule", "Cylinder", "Ellipsoid", "InspectionPoint", "InvalidModelError", "Limits",
    "Mission", "Mode", "Plan", "QpmpcError", "ShapeError", "SolveResult", "SolveStatus", "SolverError",
    "Sphere", "Station", "StepInfo", "Thruster", "Vehicle",
]
