# Vehicle `small-tank-inspector`: the built-in reference inspector (sim/data/default.yaml) with a
# 0.04 kg tank (15.7 N s at Isp 40 s) instead of 0.5 kg: less than the reference flyby needs
# (~30 N s nominal), so the bingo reserve (safety/margins.py) must end the flight held with
# propellant left (issue 12 item 4). NOT a real vehicle.
name: small_tank_inspector
mass: 10.0
inertia: [[0.1989, 0.0, 0.0], [0.0, 0.185, 0.0], [0.0, 0.0, 0.2104]]   # kg m^2, principal axes = B
radius: 0.3
isp: 40.0
limits: {v_max: 0.3, w_max: 0.15}
# The tank is the only difference from the built-in vehicle: 0.04 kg (part of the 10 kg); the
# camera is the built-in one.
propellant_mass: 0.04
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
