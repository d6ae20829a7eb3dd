# Built-in vehicle `default`: the project's reference inspector, in the qpmpc vehicle format
# (shared/CONTRACT.md, "Vehicle file").
#
# Provenance: shared/reference/freeflyer.yaml (ref_inspector_10kg). From the paper: mass 10 kg,
# enclosing sphere radius 0.3 m, 12 thrusters in force/torque pairs, cold gas Isp 40 s.
# Engineering choices (flagged there): inertia scaled from Astrobee's measured inertia, 0.5 N per
# thruster, 0.12 m moment arm on a 0.34 m cube. See shared/reference/SOURCES.md.
# Limits are the reference mission's (0.3 m/s, 0.15 rad/s), well inside freeflyer.yaml's upper
# bounds (2.0 m/s, 0.5 rad/s).
# Thrusters T0..T11 in the reference order (thruster i is input u[i]); `direction` is the unit
# force on the body (the reference's force_dir), exhaust leaves along -direction.

name: ref_inspector_10kg
mass: 10.0
inertia: [[0.1989, 0.0, 0.0], [0.0, 0.185, 0.0], [0.0, 0.0, 0.2104]]   # kg m^2, principal axes = B
radius: 0.3
isp: 40.0
limits: {v_max: 0.3, w_max: 0.15}
# Propellant and camera as shared/CONTRACT.md ("Additions") gives them for the built-in vehicle:
# a 0.5 kg tank (part of the 10 kg), the inspection camera along body +x (the attitudes of the
# reference route point +x at the target), 60 deg full field of view, useful from 0.5 to 5.0 m.
propellant_mass: 0.5
camera: {boresight: [1.0, 0.0, 0.0], fov_deg: 60.0, range: [0.5, 5.0]}
thrusters:
  - {position: [-0.17, 0.0, 0.12], direction: [1.0, 0.0, 0.0], f_max: 0.5}   # T0
  - {position: [-0.17, 0.0, -0.12], direction: [1.0, 0.0, 0.0], f_max: 0.5}   # T1
  - {position: [0.17, 0.0, 0.12], direction: [-1.0, 0.0, 0.0], f_max: 0.5}   # T2
  - {position: [0.17, 0.0, -0.12], direction: [-1.0, 0.0, 0.0], f_max: 0.5}   # T3
  - {position: [0.12, -0.17, 0.0], direction: [0.0, 1.0, 0.0], f_max: 0.5}   # T4
  - {position: [-0.12, -0.17, 0.0], direction: [0.0, 1.0, 0.0], f_max: 0.5}   # T5
  - {position: [0.12, 0.17, 0.0], direction: [0.0, -1.0, 0.0], f_max: 0.5}   # T6
  - {position: [-0.12, 0.17, 0.0], direction: [0.0, -1.0, 0.0], f_max: 0.5}   # T7
  - {position: [0.0, 0.12, -0.17], direction: [0.0, 0.0, 1.0], f_max: 0.5}   # T8
  - {position: [0.0, -0.12, -0.17], direction: [0.0, 0.0, 1.0], f_max: 0.5}   # T9
  - {position: [0.0, 0.12, 0.17], direction: [0.0, 0.0, -1.0], f_max: 0.5}   # T10
  - {position: [0.0, -0.12, 0.17], direction: [0.0, 0.0, -1.0], f_max: 0.5}   # T11
