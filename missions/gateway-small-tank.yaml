# The reference route (gateway.yaml, same points and times) flown by the reference inspector with
# a 0.04 kg tank (small-tank-inspector.yaml): the route needs more propellant than it carries, so
# the monitor's bingo reserve must end the flight held before the tank is empty (issue 12 item 4).

name: gateway-inspection-small-tank
station: gateway        # built-in (sim/data/gateway.yaml)
vehicle: small-tank-inspector.yaml   # the reference inspector with a 0.04 kg tank
mode: linger
limits: {v_max: 0.3, w_max: 0.15}
inspection_points:
  - {t: 0.0, t_l: 0.0, r: [0.5, -4.3, 7.4], q: [0.0, 0.0, 0.707106781, 0.707106781], r_in: 1.0}   # WP1: ESPRIT_LUNAR_VIEW
  - {t: 43.0, t_l: 3.0, r: [-1.0, -3.05, -1.85], q: [0.190388086, -0.190388086, 0.680993669, 0.680993669], r_in: 1.0}   # WP2: HALO
  - {t: 75.0, t_l: 3.0, r: [-6.55, -1.6, -3.15], q: [0.369842718, -0.369842718, 0.602674343, 0.602674343], r_in: 1.0}   # WP3: PPE
  - {t: 128.0, t_l: 3.0, r: [4.4, 0.0, -4.2], q: [0.707106781, 0.0, 0.707106781, 0.0], r_in: 1.0}   # WP4: LUNAR_I_HAB
  - {t: 162.0, t_l: 3.0, r: [10.0, -2.97, -2.97], q: [0.270598050, -0.270598050, 0.653281482, 0.653281482], r_in: 1.0}   # WP5: LUNAR_I_HAB
  - {t: 187.0, t_l: 3.0, r: [7.25, -4.2, 0.0], q: [0.0, 0.0, 0.707106781, 0.707106781], r_in: 1.0}   # WP6: LUNAR_I_HAB
  - {t: 212.0, t_l: 3.0, r: [4.6, -2.97, 2.97], q: [-0.270598050, 0.270598050, 0.653281482, 0.653281482], r_in: 1.0}   # WP7: LUNAR_I_HAB
