# Inspection of the `outpost` station (outpost-station.yaml, a small station of our own) by the
# reference 10 kg inspector: the benchmark suite's "different station" class (issue 11).
# Six points ~1.5-2 m outside the keep-out ellipsoids: along the core's -y side, round the
# node's +x end, over the docked capsule and back above the core. Attitudes point body +x (the
# camera) at the nearest module: +y (90 deg about z), -x (180 deg about z), -z (90 deg about y).
# Arrival times: cruise at ~0.25 m/s plus 5 s per leg plus the previous 3 s linger.
name: outpost-inspection
station: outpost-station.yaml
vehicle: default
mode: linger
limits: {v_max: 0.3, w_max: 0.15}
inspection_points:
  - {t: 0.0, t_l: 0.0, r: [-3.5, -3.4, 0.0], q: [0.0, 0.0, 0.707106781, 0.707106781], r_in: 1.0}
  - {t: 28.0, t_l: 3.0, r: [1.5, -3.4, 0.0], q: [0.0, 0.0, 0.707106781, 0.707106781], r_in: 1.0}
  - {t: 59.0, t_l: 3.0, r: [6.8, -1.5, 0.0], q: [0.0, 0.0, 1.0, 0.0], r_in: 1.0}
  - {t: 84.0, t_l: 3.0, r: [6.8, 2.6, 1.2], q: [0.0, 0.0, 1.0, 0.0], r_in: 1.0}
  - {t: 105.0, t_l: 3.0, r: [4.0, 3.2, 2.6], q: [0.0, 0.707106781, 0.0, 0.707106781], r_in: 1.0}
  - {t: 126.0, t_l: 3.0, r: [1.0, 2.6, 2.6], q: [0.0, 0.707106781, 0.0, 0.707106781], r_in: 1.0}
