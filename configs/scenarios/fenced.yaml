# A geofence the straight line leaves: the inclusion polygon has a notch cut into it from the south, across the
# straight line to the target, so the formation flies north round it; an exclusion circle and a no-fly polygon
# stand beside the way, and a ceiling caps the climb. Four heterogeneous quadrotors in a diamond.
name: fenced
description: Four quadrotors round a notch in their geofence, past an exclusion circle and a no-fly square
origin: {latitude: 47.397742, longitude: 8.545594, altitude: 488.0}
map:
  min: [-20.0, -35.0, 0.0]
  max: [180.0, 65.0, 40.0]
  resolution: 1.0
safety_distance: 2.0
obstacles:
  - {kind: cylinder, center: [130.0, 10.0], radius: 4.0, top: 40.0}
geofence:
  inclusion: [[-15, -30], [60, -30], [60, 22], [95, 22], [95, -30], [175, -30], [175, 60], [-15, 60]]
  exclusions:
    - {center: [30.0, 45.0], radius: 6.0}
    - polygon: [[110, 40], [125, 40], [125, 58], [110, 58]]
  min_altitude: 0.0
  max_altitude: 35.0
  action: hold
formation:
  leader_start: [0.0, 0.0, 0.0]
  vehicles:
    - {sysid: 1, type: quad_a, offset: [2.0, 0.0, 0.0]}
    - {sysid: 2, type: quad_b, offset: [0.0, 2.0, 0.0]}
    - {sysid: 3, type: quad_a, offset: [-2.0, 0.0, 0.0]}
    - {sysid: 4, type: quad_b, offset: [0.0, -2.0, 0.0]}
target: [160.0, 0.0, 20.0]
planner:
  method: proposed
  predictor: cnn_lstm_stream
