# The scenario of Qian et al., Drones 2025, section 4.2.
# The paper does not publish its obstacles: these vertical cylinders are ours. Four stand
# on the straight line from the start to the target (at 20, 40, 60 and 80 % of the way)
# and five more beside it, so the formation must weave, not just fly straight.
name: paper
description: Four heterogeneous quadrotors (types A B A B) from (0, 0, 0) to (175, 175, 50) through nine cylinders
origin: {latitude: 47.397742, longitude: 8.545594, altitude: 488.0}
map:
  min: [-20.0, -20.0, -5.0]
  max: [200.0, 200.0, 100.0]
  resolution: 1.0
safety_distance: 2.0
obstacles:
  - {kind: cylinder, center: [35.0, 35.0], radius: 7.0, top: 100.0}
  - {kind: cylinder, center: [70.0, 70.0], radius: 8.0, top: 100.0}
  - {kind: cylinder, center: [105.0, 105.0], radius: 7.0, top: 100.0}
  - {kind: cylinder, center: [140.0, 140.0], radius: 8.0, top: 100.0}
  - {kind: cylinder, center: [60.0, 30.0], radius: 6.0, top: 100.0}
  - {kind: cylinder, center: [30.0, 70.0], radius: 6.0, top: 100.0}
  - {kind: cylinder, center: [120.0, 80.0], radius: 7.0, top: 100.0}
  - {kind: cylinder, center: [85.0, 130.0], radius: 7.0, top: 100.0}
  - {kind: cylinder, center: [160.0, 110.0], radius: 6.0, top: 100.0}
formation:
  leader_start: [0.0, 0.0, 0.0]
  vehicles:
    - {sysid: 1, type: quad_a, offset: [-2.0, 0.0, 0.0]}
    - {sysid: 2, type: quad_b, offset: [2.0, 0.0, 0.0]}
    - {sysid: 3, type: quad_a, offset: [-2.0, -2.0, 0.0]}
    - {sysid: 4, type: quad_b, offset: [2.0, -2.0, 0.0]}
target: [175.0, 175.0, 50.0]
planner:
  method: proposed
  predictor: cnn_lstm_stream
