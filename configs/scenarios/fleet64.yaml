# Sixty-four heterogeneous quadrotors (32 of type A, 32 of type B, interleaved) in an 8 x 8 grid 3 m apart, from
# the ground at (0, 0) to (300, 0, 20) past seven cylinders: the scale of fleet the station is built for.
# gcs plan fleet64 flies it offline; docs/planning.md tells how the planner keeps its 100 ms at this size.
name: fleet64
description: Sixty-four quadrotors (32 A, 32 B) in an 8 x 8 grid, 3 m apart, past seven cylinders to (300, 0, 20)
origin: {latitude: 47.397742, longitude: 8.545594, altitude: 488.0}
map:
  min: [-40.0, -90.0, -5.0]
  max: [340.0, 90.0, 60.0]
  resolution: 1.0
safety_distance: 2.0
obstacles:
  - {kind: cylinder, center: [70.0, -45.0], radius: 6.0, top: 60.0}
  - {kind: cylinder, center: [70.0, 42.0], radius: 7.0, top: 60.0}
  - {kind: cylinder, center: [130.0, 0.0], radius: 8.0, top: 60.0}
  - {kind: cylinder, center: [130.0, 70.0], radius: 5.0, top: 60.0}
  - {kind: cylinder, center: [190.0, -38.0], radius: 7.0, top: 60.0}
  - {kind: cylinder, center: [190.0, 36.0], radius: 6.0, top: 60.0}
  - {kind: cylinder, center: [250.0, 4.0], radius: 7.0, top: 60.0}
formation:
  leader_start: [0.0, 0.0, 0.0]
  shape: {kind: grid, spacing: 3.0, types: {quad_a: 32, quad_b: 32}}
target: [300.0, 0.0, 20.0]
planner:
  method: proposed
  predictor: cnn_lstm_stream
