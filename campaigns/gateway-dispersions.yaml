# Dispersions of the large monitor-on campaign (issue 13; docs/campaign.md has the format):
#   qpmpc campaign missions/gateway.yaml --runs 1000 --seed 2027 --workers 2 --mode flyby \
#       --monitor on --dispersions campaigns/gateway-dispersions.yaml --out runs/campaign1000
# Faults as the default draws (stuck off 1-4, weight 2; stuck on 1-2, weight 1) plus weak
# thrusters and a few fault-free flights; every flight also has initial-state, model and
# navigation errors, sampled by Latin hypercube.
sampling: latin-hypercube
faults:
  onset_s: {dist: uniform, low: 5.0, high: 60.0}
  after_onset_s: 45.0
  # a flight the monitor latched that is not held at rest 45 s after the onset flies on, up to
  # 90 s more, until it is (the census window hid four collisions and keep-out entries)
  settle_s: 90.0
  classes:
    - {name: stuck-off, kind: off, count: [1, 4], weight: 2}
    - {name: stuck-on, kind: on, count: [1, 2], weight: 1}
    - {name: weak, kind: scale, count: 1, scale: {dist: uniform, low: 0.2, high: 0.8}, weight: 0.5}
    - {name: nominal, kind: none, weight: 0.1}
initial:
  position_m: {dist: normal, sigma: 0.05}
  velocity_mps: {dist: normal, sigma: 0.005}
  attitude_rad: {dist: normal, sigma: 0.02}
model:
  mass_scale: {dist: uniform, low: 0.95, high: 1.05}
  inertia_scale: {dist: uniform, low: 0.9, high: 1.1}
navigation:
  noise:
    position_m: 0.002
    velocity_mps: 0.0005
    attitude_rad: 0.001
    rate_radps: 0.0002
  bias:
    position_m: {dist: normal, sigma: 0.005}
    velocity_mps: 0.0
    attitude_rad: 0.0
    rate_radps: 0.0
