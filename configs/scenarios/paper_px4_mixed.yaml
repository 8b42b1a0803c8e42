# The paper's mission (paper.yaml) for a heterogeneous PX4 fleet: vehicles 1 and 3 stock PX4 SIH
# quadrotors (px4_sih_quadx), 2 and 4 a heavier SIH airframe (px4_sih_heavy: SIH_MASS=1.5,
# SIH_T_MAX=7, SIH_KDV=1.2), learned from one calibration flight by gcs calibrate and gcs learn
# (docs/calibration.md). Planned with each type's learned response.
name: paper_px4_mixed
description: The paper's mission for two stock and two heavy PX4 SIH quadrotors (px4_sih_quadx, px4_sih_heavy) from (0, 0, 0) to (175, 175, 50) through nine cylinders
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
    - {sysid: 1, type: px4_sih_quadx, offset: [-2.0, 0.0, 0.0]}
    - {sysid: 2, type: px4_sih_heavy, offset: [2.0, 0.0, 0.0]}
    - {sysid: 3, type: px4_sih_quadx, offset: [-2.0, -2.0, 0.0]}
    - {sysid: 4, type: px4_sih_heavy, offset: [2.0, -2.0, 0.0]}
target: [175.0, 175.0, 50.0]
planner:
  method: proposed
  predictor: response
