# Reference inspection mission: the 7-waypoint route of shared/reference/inspection_route.md
# around the built-in approximate Lunar Gateway (41.31 m polyline, ~2 m standoff).
#
# Positions are the route's, exact. Quaternions (B -> S) are scalar-last [x, y, z, w]: the
# route's scalar-first [w, x, y, z] reordered, recomputed to 9 digits from the route's own
# definition (body +x = boresight to the closest target surface point, body +z = station +z
# projected orthogonal to it, or station +x when the boresight is along z); they agree with the
# route's 6-digit values within 5e-7.
#
# Arrival times: cruise at ~0.25 m/s plus 5 s of acceleration per leg, plus the 3 s linger at
# the previous point, rounded up to the next second:
#   t[i+1] = t[i] + t_l[i] + L[i] / 0.25 + 5     (legs L = 9.45, 5.88, 11.12, 6.46, 4.23, 4.17 m)

name: gateway-inspection
station: gateway        # built-in (sim/data/gateway.yaml)
vehicle: default        # built-in (sim/data/default.yaml)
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
