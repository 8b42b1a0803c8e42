name: pocket
description: Six heterogeneous quadrotors past a U-shaped trap facing the target,
  among cylinders
origin:
  latitude: 47.397742
  longitude: 8.545594
  altitude: 488.0
map:
  min:
  - 0.0
  - 0.0
  - 0.0
  max:
  - 160.0
  - 100.0
  - 40.0
  resolution: 1.0
obstacles:
- min:
  - 70.0
  - 30.0
  - 0.0
  max:
  - 74.0
  - 70.0
  - 40.0
  kind: box
- min:
  - 50.0
  - 30.0
  - 0.0
  max:
  - 74.0
  - 34.0
  - 40.0
  kind: box
- min:
  - 50.0
  - 66.0
  - 0.0
  max:
  - 74.0
  - 70.0
  - 40.0
  kind: box
- kind: cylinder
  center:
  - 35.0
  - 20.0
  radius: 5.0
  bottom: 0.0
  top: 40.0
- kind: cylinder
  center:
  - 35.0
  - 80.0
  radius: 5.0
  bottom: 0.0
  top: 40.0
- kind: cylinder
  center:
  - 100.0
  - 20.0
  radius: 6.0
  bottom: 0.0
  top: 40.0
- kind: cylinder
  center:
  - 105.0
  - 82.0
  radius: 6.0
  bottom: 0.0
  top: 40.0
- kind: cylinder
  center:
  - 125.0
  - 50.0
  radius: 5.0
  bottom: 0.0
  top: 40.0
safety_distance: 2.0
separation_margin: 0.5
formation:
  leader_start:
  - 10.0
  - 50.0
  - 10.0
  vehicles:
  - sysid: 1
    type: quad_a
    offset:
    - -2.0
    - 2.0
    - 0.0
  - sysid: 2
    type: quad_b
    offset:
    - 2.0
    - 2.0
    - 0.0
  - sysid: 3
    type: quad_a
    offset:
    - -2.0
    - 0.0
    - 0.0
  - sysid: 4
    type: quad_b
    offset:
    - 2.0
    - 0.0
    - 0.0
  - sysid: 5
    type: quad_a
    offset:
    - -2.0
    - -2.0
    - 0.0
  - sysid: 6
    type: quad_b
    offset:
    - 2.0
    - -2.0
    - 0.0
target:
- 150.0
- 50.0
- 15.0
planner:
  method: proposed
  predictor: cnn_lstm_stream
  step_range:
    low: 0.001
    high: 0.01
  rp_range:
    low: 10.0
    high: 100.0
  fixed_step: 0.01
  fixed_rp: 20.0
  apf:
    k_att: 1.0
    influence_distance: 8.0
    exponent: 2
    escape_angle: 0.35
    escape_balance: 0.5
    escape_gain: 0.5
  mopso:
    particles: 16
    iterations: 2
    archive: 30
    inertia: 0.5
    cognitive: 1.5
    social: 1.5
    seed: 0
  max_acceleration: 3.5
  time_limit: 120.0
  arrival_tolerance: 1.0
  scoring_vehicles: 8
