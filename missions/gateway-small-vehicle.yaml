# The reference route (gateway.yaml, same points and times) flown by the smaller vehicle of
# small-inspector.yaml: the benchmark suite's "smaller vehicle" class (issue 11).
# Limits 0.25 m/s (the route's times are built for a 0.25 m/s cruise).
name: gateway-inspection-small-vehicle
station: gateway
vehicle: small-inspector.yaml   # 4 kg, 0.2 m, 0.2 N thrusters
mode: linger
limits: {v_max: 0.25, w_max: 0.15}
inspection_points:
  - {t: 0.0, t_l: 0.0, r: [0.5, -4.3, 7.4], q: [0.0, 0.0, 0.707106781, 0.707106781], r_in: 1.0}   # WP1: ESPRIT_LUNAR_VIEW
  - {t: 43.0, t_l: 3.0, r: [-1.0, -3.05, -1.85], q: [0.190388086, -0.190388086, 0.680993669, 0.680993669], r_in: 1.0}   # WP2: HALO
  - {t: 75.0, t_l: 3.0, r: [-6.55, -1.6, -3.15], q: [0.369842718, -0.369842718, 0.602674343, 0.602674343], r_in: 1.0}   # WP3: PPE
  - {t: 128.0, t_l: 3.0, r: [4.4, 0.0, -4.2], q: [0.707106781, 0.0, 0.707106781, 0.0], r_in: 1.0}   # WP4: LUNAR_I_HAB
  - {t: 162.0, t_l: 3.0, r: [10.0, -2.97, -2.97], q: [0.270598050, -0.270598050, 0.653281482, 0.653281482], r_in: 1.0}   # WP5: LUNAR_I_HAB
  - {t: 187.0, t_l: 3.0, r: [7.25, -4.2, 0.0], q: [0.0, 0.0, 0.707106781, 0.707106781], r_in: 1.0}   # WP6: LUNAR_I_HAB
  - {t: 212.0, t_l: 3.0, r: [4.6, -2.97, 2.97], q: [-0.270598050, 0.270598050, 0.653281482, 0.653281482], r_in: 1.0}   # WP7: LUNAR_I_HAB
