"""Every threshold of the runtime monitor and the fallback, in one place, with the reason for it.

How the margins nest (distances are *sphere clearances*: from the vehicle sphere's surface to the
true shape of the nearest body):

.. code-block:: text

    nominal flight        ~1.4 m   (the route keeps ~2 m between the centre and module surfaces)
    MPC keep-out          >= 0 m + the MPC's own keep-out margin (required > PLAN_CLEARANCE_M)
    monitor: plan         PLAN_CLEARANCE_M     = 0.05 m  (the predicted sweep of the plan)
    monitor: state, brake MONITOR_CLEARANCE_M  = 0.05 m  (now, and along the braking path)
    collision             0 m

The planner's keep-out ellipsoids are derived to *enclose the shape grown by the vehicle radius*
(``qpmpc.station.enclosing_ellipsoid``), so a vehicle centre outside every ellipsoid has sphere
clearance >= 0 from the true shapes; in practice much more, since an ellipsoid reaches well past
the shape it encloses except at its principal vertices. The MPC then keeps its centre a keep-out
margin outside the ellipsoids (to cover solver tolerance and the motion between knots). That
margin must be larger than the monitor's plan trigger, so that a nominal plan, satisfied to
tolerance, never trips ``plan_clearance``: the relation the MPC has to respect is
``MPC keep-out margin > PLAN_CLEARANCE_M`` (``MIN_MPC_KEEP_OUT_MARGIN_M`` below states it).

The monitor's own triggers are small on purpose: the monitor is the second line of defence and
must not fire on a flight that the planner keeps safe; reachability is what makes a small margin
enough, because it fires while the vehicle can still brake to a stop outside the margin.
"""

from __future__ import annotations

# ---- geometry --------------------------------------------------------------------------------

#: [m] Trigger when the measured sphere clearance, or the smallest clearance along the braking
#: path (reachability), falls below this. Covers the sampling error of the sweep (2.3 mm at the
#: default spacing), the position error of the state estimate and one period of motion at v_max
#: (0.3 m/s x 0.1 s = 0.03 m) without approaching the nominal ~1.4 m passes.
MONITOR_CLEARANCE_M = 0.05

#: [m] Trigger when the plan's predicted sweep (the vehicle sphere moved along the predicted
#: positions) comes closer than this to a body.
PLAN_CLEARANCE_M = 0.05

#: [m] What the MPC's keep-out margin must exceed so that nominal plans never trip the monitor
#: (documentation of the relation; the monitor does not read the MPC's value).
MIN_MPC_KEEP_OUT_MARGIN_M = PLAN_CLEARANCE_M

#: [m] Trigger when the vehicle centre (measured, or any predicted state) lies further than this
#: outside the keep-in tube. The MPC enforces an inscribed m-gon of the tube (conservative by
#: 1 - cos(pi/m) of the radius) and softly, so small overshoots are expected; a tube excursion
#: is a departure from the approved corridor, not a collision by itself.
TUBE_TOLERANCE_M = 0.10

# ---- reachability ----------------------------------------------------------------------------

#: [-] Fraction of the LP braking deceleration that the fallback is assumed to achieve (its
#: allocation also spends thrust on holding attitude, and the LP is the ideal).
REACH_DECEL_FACTOR = 0.8

#: [s] Extra time before braking starts, on top of one control period (the command computed at
#: the trigger reaches the thrusters one period later). 0: the period is the latency.
REACH_EXTRA_LATENCY_S = 0.0

#: [m/s] Below this speed the vehicle counts as at rest (no braking path).
REST_SPEED_MPS = 0.005

#: [s] Coasting horizon used to look for a collision when no braking is possible at all.
UNSTOPPABLE_HORIZON_S = 60.0

# ---- model residual --------------------------------------------------------------------------
# The residual is the error-state difference between the measured state and one RK4 step of the
# model from the previous measured state with the previous command. Velocity residuals are
# compared as equivalent accelerations (residual / dt) so that the thresholds do not depend on
# the control rate. The model's known error: the plant integrates the same rigid body with its
# own integrator (differences ~1e-6 m/s per step with an exact state read-out) and may carry
# mass/inertia mismatch (campaign perturbations of a few percent); the relative term covers a
# mismatch of RESIDUAL_MODEL_REL_ERR of the commanded acceleration. The absolute floors are the
# effect of 0.08 N on 10 kg and of 0.008 N m on ~0.2 kg m^2: one 0.5 N thruster stuck off while
# commanded above ~0.1 N exceeds them (0.1 N x 0.12 m / 0.2 kg m^2 = 0.06 rad/s^2). A plant
# with a noisy state estimate needs larger floors (noise / dt).

#: [m/s^2] Absolute floor of the translational residual, as an acceleration.
RESIDUAL_ACCEL_MPS2 = 0.008
#: [rad/s^2] Absolute floor of the rotational residual, as an angular acceleration.
RESIDUAL_ANG_ACCEL_RADPS2 = 0.04
#: [-] Relative model error: the thresholds grow by this fraction of the commanded (linear and
#: angular) acceleration.
RESIDUAL_MODEL_REL_ERR = 0.15
#: [m] Position residual per step that counts as a jump of the state (estimate or plant fault).
RESIDUAL_POS_M = 0.02
#: [rad] Attitude residual per step that counts as a jump.
RESIDUAL_ATT_RAD = 0.02
#: [-] Consecutive exceedances before the residual triggers (a single sample can be a glitch).
RESIDUAL_CONSECUTIVE = 3
#: [-] Longest run of exceedance steps kept for isolating the failed thrusters.
RESIDUAL_WINDOW = 8
#: [N] A thruster commanded less than this gives no evidence of being stuck off.
RESIDUAL_MIN_COMMAND_N = 0.05
#: [-] Largest number of simultaneous thruster faults the isolation tries to explain.
RESIDUAL_MAX_FAULTS = 4

# ---- solver health ---------------------------------------------------------------------------

#: [-] Trigger after this many consecutive steps whose QP was not solved to tolerance (the MPC
#: flies the shifted previous plan meanwhile; a few are tolerable, a streak is not).
MAX_CONSECUTIVE_QP_FAILURES = 3

#: [m] (or m/s) Trigger when the slack used on a safety constraint group (``keep_out``,
#: ``keep_in``) exceeds this: the MPC had to relax a safety constraint.
SLACK_TOL = 1e-3

#: [-] A step misses its deadline when its total_ms exceeds the control period times this.
DEADLINE_FACTOR = 1.0
#: [-] Trigger after this many consecutive missed deadlines (one late step only holds the previous
#: command one period longer, which the plan covers; a streak means the controller cannot keep up).
MAX_CONSECUTIVE_DEADLINE_MISSES = 3

#: [-] Largest accepted | |q| - 1 | of a measured attitude quaternion.
QUAT_NORM_TOL = 1e-3

#: [N] A command below -this or above f_max + this is out of bounds (a QP solution may sit a
#: solver tolerance outside its box; the plant clips that).
INPUT_BOUND_TOL_N = 1e-3

# ---- fallback --------------------------------------------------------------------------------

#: [m] Hold no closer than this to any body (sphere clearance): backs away along the outward
#: normal of the nearest body when the rest point is closer.
FALLBACK_STANDOFF_M = 0.30
#: [m/s] Speed limit of the back-away and of returning to the hold point.
FALLBACK_APPROACH_SPEED_MPS = 0.05

#: [rad/s] the body rate a fallback turn never exceeds (and the turn time reachability assumes).
#: Not the mission's ``w_max`` (0.1 to 0.15 rad/s, a planning and imaging limit): a stop outranks
#: it, and at 0.15 rad/s a 90 degree turn alone takes 10 s of coasting. 0.5 rad/s turns 90 degrees
#: in ~4 s with the default vehicle's couples (0.12 N m on ~0.2 kg m^2), which is what lets it stop
#: inside a 1 m tube after losing the thrusters that push against its velocity.
FALLBACK_MAX_RATE_RADPS = 0.5
