"""The constraints of the controller's QP, one class per group of rows behind one interface.

See :mod:`qpmpc.constraints.base` for the interface (declare the rows once, write their values
each step with ``update(ctx)``) and docs/extending.md for adding one. The default set, in the
order the controllers register them:

========================  ==============================  =====  ===========
class                     rows                            kind   slack group
========================  ==============================  =====  ===========
:class:`DynamicsRows`     ``init``, ``dyn``               hard   --
:class:`InputBounds`      ``thrust``                      hard   --
:class:`VelocityRateBoxes` ``box``                        soft   ``box``
:class:`KeepOutRows`      ``ko``                          soft   ``keep_out``
:class:`KeepInTube`       ``tube``                        soft   ``keep_in``
:class:`ProgressBounds`   ``prog`` (flyby)                bound  --
:class:`SlackSigns`       ``slack``                       slack  --
========================  ==============================  =====  ===========

Opt-in: :class:`PointingCone` (camera pointing, soft with its own slack group or hard).
"""

from .base import Constraint, StepContext
from .boxes import VelocityRateBoxes
from .dynamics import DynamicsRows, check_mask, structural_mask
from .inputs import InputBounds
from .keepout import KeepOutRows
from .pointing import PointingCone
from .progress import ProgressBounds
from .slacks import SlackSigns
from .tube import KeepInTube

__all__ = ["Constraint", "DynamicsRows", "InputBounds", "KeepInTube", "KeepOutRows", "PointingCone", "ProgressBounds",
           "SlackSigns", "StepContext", "VelocityRateBoxes", "check_mask", "structural_mask"]
