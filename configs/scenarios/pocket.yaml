# A local-minimum trap: a U of walls opening towards the start stands on the straight line to the
# target, with cylinders on either side of it. Plain APF stalls in the U; the improved APF's escape
# force slides into its corners; the planner's guide leads round it. Six vehicles in a 2 x 3 block,
# alternating quad_a and quad_b.
name: pocket
description: Six heterogeneous quadrotors past a U-shaped trap facing the target, among cylinders
origin: {latitude: 47.397742, longitude: 8.545594, altitude: 488.0}
map:
  min: [0.0, 0.0, 0.0]
  max: [160.0, 100.0, 40.0]
  resolution: 1.0
safety_distance: 2.0
obstacles:
  - {kind: box, min: [70.0, 30.0, 0.0], max: [74.0, 70.0, 40.0]}   # the U's back wall
  - {kind: box, min: [50.0, 30.0, 0.0], max: [74.0, 34.0, 40.0]}   # its arms
  - {kind: box, min: [50.0, 66.0, 0.0], max: [74.0, 70.0, 40.0]}
  - {kind: cylinder, center: [35.0, 20.0], radius: 5.0, top: 40.0}
  - {kind: cylinder, center: [35.0, 80.0], radius: 5.0, top: 40.0}
  - {kind: cylinder, center: [100.0, 20.0], radius: 6.0, top: 40.0}
  - {kind: cylinder, center: [105.0, 82.0], radius: 6.0, top: 40.0}
  - {kind: cylinder, center: [125.0, 50.0], radius: 5.0, top: 40.0}
formation:
  leader_start: [10.0, 50.0, 10.0]
  vehicles:
    - {sysid: 1, type: quad_a, offset: [-2.0, 2.0, 0.0]}
    - {sysid: 2, type: quad_b, offset: [2.0, 2.0, 0.0]}
    - {sysid: 3, type: quad_a, offset: [-2.0, 0.0, 0.0]}
    - {sysid: 4, type: quad_b, offset: [2.0, 0.0, 0.0]}
    - {sysid: 5, type: quad_a, offset: [-2.0, -2.0, 0.0]}
    - {sysid: 6, type: quad_b, offset: [2.0, -2.0, 0.0]}
target: [150.0, 50.0, 15.0]
planner:
  method: proposed
  predictor: cnn_lstm_stream
