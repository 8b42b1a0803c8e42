name: paper
description: Four heterogeneous quadrotors (types A B A B) from (0, 0, 0) to (175,
  175, 50) through nine cylinders
origin:
  latitude: 47.397742
  longitude: 8.545594
  altitude: 488.0
map:
  min:
  - -20.0
  - -20.0
  - -5.0
  max:
  - 200.0
  - 200.0
  - 100.0
  resolution: 1.0
obstacles:
- kind: cylinder
  center:
  - 35.0
  - 35.0
  radius: 7.0
  bottom: 0.0
  top: 100.0
- kind: cylinder
  center:
  - 70.0
  - 70.0
  radius: 8.0
  bottom: 0.0
  top: 100.0
- kind: cylinder
  center:
  - 105.0
  - 105.0
  radius: 7.0
  bottom: 0.0
  top: 100.0
- kind: cylinder
  center:
  - 140.0
  - 140.0
  radius: 8.0
  bottom: 0.0
  top: 100.0
- kind: cylinder
  center:
  - 60.0
  - 30.0
  radius: 6.0
  bottom: 0.0
  top: 100.0
- kind: cylinder
  center:
  - 30.0
  - 70.0
  radius: 6.0
  bottom: 0.0
  top: 100.0
- kind: cylinder
  center:
  - 120.0
  - 80.0
  radius: 7.0
  bottom: 0.0
  top: 100.0
- kind: cylinder
  center:
  - 85.0
  - 130.0
  radius: 7.0
  bottom: 0.0
  top: 100.0
- kind: cylinder
  center:
  - 160.0
  - 110.0
  radius: 6.0
  bottom: 0.0
  top: 100.0
safety_distance: 2.0
separation_margin: 0.5
formation:
  leader_start:
  - 0.0
  - 0.0
  - 0.0
  vehicles:
  - sysid: 1
    type: quad_a
    offset:
    - -2.0
    - 0.0
    - 0.0
  - sysid: 2
    type: quad_b
    offset:
    - 2.0
    - 0.0
    - 0.0
  - sysid: 3
    type: quad_a
    offset:
    - -2.0
    - -2.0
    - 0.0
  - sysid: 4
    type: quad_b
    offset:
    - 2.0
    - -2.0
    - 0.0
target:
- 175.0
- 175.0
- 50.0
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
geofence: null
