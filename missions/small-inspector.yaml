# Vehicle `small-inspector`: a smaller free flyer than the 10 kg reference (NOT a real vehicle),
# for the benchmark suite's "smaller vehicle" class (issue 11). 4 kg, 0.2 m enclosing sphere,
# the reference's 12-thruster layout (same directions, same order) on a 0.22 m cube with a
# 0.08 m moment arm and 0.2 N per thruster. Inertia: a uniform 0.22 m cube of 4 kg,
# m a^2 / 6 = 0.0323 kg m^2, rounded, slightly unequal to keep the axes distinct.
name: small_inspector_4kg
mass: 4.0
inertia: [[0.033, 0.0, 0.0], [0.0, 0.031, 0.0], [0.0, 0.0, 0.035]]
radius: 0.2
isp: 40.0
limits: {v_max: 0.25, w_max: 0.15}
thrusters:
  - {position: [-0.11, 0.0, 0.08], direction: [1.0, 0.0, 0.0], f_max: 0.2}    # T0
  - {position: [-0.11, 0.0, -0.08], direction: [1.0, 0.0, 0.0], f_max: 0.2}   # T1
  - {position: [0.11, 0.0, 0.08], direction: [-1.0, 0.0, 0.0], f_max: 0.2}    # T2
  - {position: [0.11, 0.0, -0.08], direction: [-1.0, 0.0, 0.0], f_max: 0.2}   # T3
  - {position: [0.08, -0.11, 0.0], direction: [0.0, 1.0, 0.0], f_max: 0.2}    # T4
  - {position: [-0.08, -0.11, 0.0], direction: [0.0, 1.0, 0.0], f_max: 0.2}   # T5
  - {position: [0.08, 0.11, 0.0], direction: [0.0, -1.0, 0.0], f_max: 0.2}    # T6
  - {position: [-0.08, 0.11, 0.0], direction: [0.0, -1.0, 0.0], f_max: 0.2}   # T7
  - {position: [0.0, 0.08, -0.11], direction: [0.0, 0.0, 1.0], f_max: 0.2}    # T8
  - {position: [0.0, -0.08, -0.11], direction: [0.0, 0.0, 1.0], f_max: 0.2}   # T9
  - {position: [0.0, 0.08, 0.11], direction: [0.0, 0.0, -1.0], f_max: 0.2}    # T10
  - {position: [0.0, -0.08, 0.11], direction: [0.0, 0.0, -1.0], f_max: 0.2}   # T11
