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

#: [m] The stop the monitor judges (``cannot_stop``) from the current state must end at least this
#: far *inside* the tube (and the stop a recovery certifies must fit within the narrowest radius
#: less this). The fallback's real stop goes further than the judged one, and the judged one
#: grows in steps: in the linger census (seed 2028) row 208 (5 off) its end went from 0.03 m
#: inside the tube to 0.10 m and then 0.83 m outside in consecutive checks, and the stop flown
#: from the latch ended 0.22 m outside. Of the 17 census rows session 17 had made worse, 11 ended
#: beyond ``TUBE_TOLERANCE_M`` with the old rule (latch once the stop leaves the tube by it); 8
#: with the stop at the edge, 7 with it 0.1 m inside, 6 with it 0.2 m inside, none worse
#: (docs/safety.md, "The stop margin").
STOP_INSIDE_M = 0.20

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
#: [-] With a stated navigation noise (``Monitor(nav_noise=...)``), each residual threshold grows
#: by this many sigmas of the noise one step's residual carries (two measurements; see
#: ``FaultIsolator.thresholds``). 5: a 3-vector of such noise exceeds it with probability ~1e-5
#: per step, and ``RESIDUAL_CONSECUTIVE`` steps in a row are needed. With the campaign's 2 mm /
#: 0.5 mm/s / 1 mrad / 0.2 mrad/s the velocity threshold becomes 0.8 + 3.5 mm/s per step, the
#: rate one 4 + 1.4 mrad/s: a 0.5 N thruster stuck on or off while commanded (30 mrad/s per step
#: through its 0.12 m arm) still exceeds it.
RESIDUAL_NOISE_SIGMAS = 5.0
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
#: [rad/s] the same for an axis-pair turn (torque of both signs about two principal axes only,
#: with net force: a couple about such an axis pushes too, so a rate costs translation: spinning
#: a ~0.2 kg m^2 body up to w on a 0.12 m arm pushes ~J w / 0.12 N s, 0.03 m/s of a 10 kg
#: vehicle's speed at 0.2 rad/s, 0.077 m/s at 0.5). On the RK4 replays of campaign seed 2027
#: rows 394 and 802 (8, 9, 11 and 3, 8, 9, 11 off) 0.2, 0.35 and 0.5 rad/s all come to rest
#: within 12 to 15 s; 0.2 travels the least in row 802 (1.02 m against 1.24 m at 0.35).
FALLBACK_PAIR_MAX_RATE_RADPS = 0.2

# ---- propellant: bingo -----------------------------------------------------------------------
# The monitor counts the propellant the vehicle used from the commands it sent (plus the force of
# a thruster known or suspected stuck on) and latches with reason ``bingo`` when the estimate of
# what is left falls to what a stop from the current speed and a hold need, plus a margin. A
# recovery supervisor never resumes after a bingo.

#: [s] how long the reserve must hold the vehicle at rest after the stop (the time to be found
#: and helped; a stuck-on thruster and its canceller burn all of it).
BINGO_HOLD_S = 60.0
#: [N] mean thrust allowed for holding at rest without a stuck-on thruster (the hold's PD against
#: noise and drift; the reference hold uses ~0.005 N on average).
BINGO_HOLD_THRUST_N = 0.02
#: [-] margin kept on top, as a fraction of the tank (the estimate's own error).
BINGO_MARGIN_FRACTION = 0.05

# ---- propellant: the tank gauge (safety/tank.py) ----------------------------------------------
# The plant's tank gauge (``sim.plant.Plant.tank_reading_kg``) against the monitor's count: an
# opposite pair stuck on burns 1 N that no residual sees (safety/tank.py).

#: [s] readings averaged for one judgement (the window's mean is compared with the baseline's).
GAUGE_WINDOW_S = 2.0
#: [s] readings the unexplained flow's slope is fitted over.
GAUGE_RATE_WINDOW_S = 10.0
#: [-] standard deviations of the difference of two window means that raise
#: ``propellant_unaccounted`` (one-sided; a flight has a few thousand overlapping windows, 6 sigma
#: keeps the false alarms below 1e-5 per flight).
GAUGE_ALARM_SIGMAS = 6.0
#: [kg] added to that threshold: what the count and the tank may differ by on a healthy flight
#: (the count integrates the sent command over the check interval, the plant each physics step;
#: ~1e-12 kg on the reference flights; 1 g is 0.39 N s at the default vehicle's Isp of 40 s).
GAUGE_COUNT_MARGIN_KG = 0.001
#: [-] standard deviations of the gauge's error (bias and window noise) taken off its reading for
#: the propellant the tank holds at least.
GAUGE_LOWER_SIGMAS = 3.0

# ---- recovery (safety/recovery.py) ----------------------------------------------------------

#: [-] Resumes after monitor triggers, at most, in one flight: a vehicle that keeps tripping the
#: monitor is held.
RECOVERY_MAX_RESUMES = 3
#: [m/s] the fallback must have the vehicle this slow (and in its hold phase) before identifying.
RECOVERY_REST_SPEED_MPS = 0.01
#: [s] identify at least this long, and until the estimate has been unchanged this long.
RECOVERY_IDENTIFY_MIN_S = 3.0
RECOVERY_STABLE_S = 3.0
#: [s] identification (and despin) that has not settled by then: stay held.
RECOVERY_IDENTIFY_TIMEOUT_S = 90.0
#: [m/s] the speed below which a certified vehicle may resume (a despin leaves a few cm/s).
RECOVERY_RESUME_SPEED_MPS = 0.03
#: Despin (safety/recovery.py): the rate is damped over this time [s], the velocity over this one
#: [s], force rows weighted this much per N (torque rows 1/0.12 per N m), and only while the
#: vehicle is slower than this [m/s] and this close to its hold point [m]. Measured on the RK4
#: model with 0, 2, 7, 9 off from 1.33 rad/s (the fallback's brake leaves it spinning): down to
#: 0.15 rad/s in 19-32 s at 0.02 m/s, 0.03-0.21 m from where it started.
RECOVERY_DESPIN_TIME_S = 1.0
RECOVERY_DESPIN_VEL_TIME_S = 2.0
RECOVERY_DESPIN_FORCE_WEIGHT = 1.5
RECOVERY_DESPIN_MAX_SPEED_MPS = 0.05
RECOVERY_DESPIN_MAX_DRIFT_M = 0.5
#: A spin about an axis whose stopping torque sign no live thruster gives (both thrusters of it
#: dead) is moved onto the other two axes through Euler's equations (safety/recovery.py,
#: ``_transfer_target``): their momentum is held at their inertia times this rate [rad/s] with
#: the signs whose product turns the blocked one toward zero, until the blocked rate is below
#: this fraction of the resume limit [-] (then the plain despin takes out the rest). An axis is
#: blocked one way when its torque that way (force allowed, nothing on the other axes) is below
#: this fraction of the largest such torque the vehicle has [-]. On the reference vehicle (J = 0.199, 0.185, 0.210 kg m^2) with 8
#: and 11 off, 0.3 rad/s turns 0.452 rad/s about x at ~0.011 rad/s per s (recovery row 286).
RECOVERY_TRANSFER_RATE_RADPS = 0.3
RECOVERY_TRANSFER_EXIT = 0.1
RECOVERY_BLOCKED_TORQUE_FRACTION = 0.05
#: [N] excitation pulse of a thruster not yet judged, and its length and the quiet time after it
#: (control steps). 0.25 N on 10 kg through a 0.12 m arm is ~12 noise units of the identifier per
#: step in velocity and ~15 in rate, enough in one step; the cancelling thrusters make the net
#: wrench zero when all are healthy, so a healthy vehicle does not move.
RECOVERY_PULSE_N = 0.25
RECOVERY_PULSE_STEPS = 2
RECOVERY_QUIET_STEPS = 3
#: [m] excite only this far (sphere clearance) from every body.
RECOVERY_EXCITE_CLEARANCE_M = 0.5
#: [N] a pulse for a thruster whose wrench the others cannot cancel (thruster 2 once 0 is dead:
#: nothing else gives +x with +y torque). It is one control step long, the others take out what
#: they can of its wrench (least squares), and the rest is a disturbance the fallback's hold
#: takes out again: on the reference vehicle 0.15 N for 0.1 s is 1.5 mm/s and 0.01 rad/s, ~7
#: noise units of the identifier in velocity and ~10 in rate. Without it such a thruster, once
#: called failed, could never be shown working and was certified off (recovery row 62: 0 and 9
#: off, 2 certified off too).
RECOVERY_UNCANCELLED_PULSE_N = 0.15
#: [m/s], [rad/s] an uncancelled pulse only from this close to rest.
RECOVERY_UNCANCELLED_MAX_SPEED_MPS = 0.01
RECOVERY_UNCANCELLED_MAX_RATE_RADPS = 0.02
#: [s] certification waits for such a pulse (for the hold to settle) this long into the
#: identification at most; after that the thruster stays unverified (counted off, as before).
RECOVERY_UNCANCELLED_WAIT_S = 30.0
#: [m] a resumed flight's stopping distance in every direction must fit within the tube's
#: narrowest radius plus TUBE_TOLERANCE_M less this allowance for the lateral deviation it flies
#: with (0.1 m measured at most on the reference flyby, doubled).
RECOVERY_LATERAL_ALLOWANCE_M = 0.2
#: [m/s] below this degraded speed limit the route is not worth flying: stay held.
RECOVERY_MIN_SPEED_MPS = 0.02
#: [rad] a resumed flight's rate limit is what can be stopped within this turn.
RECOVERY_RATE_STOP_RAD = 0.1
#: [-] factor on the rest-of-route impulse estimate's translation and attitude parts (tracking,
#: contouring and corner corrections). The estimate itself already assumes a stop and a start at
#: every remaining point at the degraded speed limit in the costliest direction: on the nominal
#: reference flyby it gives ~118 N s against 30 N s flown.
RECOVERY_ROUTE_FACTOR = 2.0
#: [-] points of the certificate's end-approach profile (distances short of the route's end,
#: spaced quadratically: the speed whose stop fits grows like a square root there)
RECOVERY_END_PROFILE_POINTS = 25
#: [-] a thruster identified with a thrust factor below this counts as off for certification.
RECOVERY_SCALE_AS_OFF = 0.5
#: trigger reasons after which a flight is never resumed (the propellant is the reserve)
RECOVERY_NO_RESUME_REASONS = frozenset({"bingo"})
