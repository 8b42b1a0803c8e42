# The scenario of Qian et al., Drones 2025, section 4 (SPEC.md section 9).
# The planner issue adds the map and obstacles; the closed-loop runner reads `formation`.
name: paper
description: Four heterogeneous quadrotors (types A B A B) from (0, 0, 0) to (175, 175, 50)
formation:
  leader_start: [0.0, 0.0, 0.0]
  vehicles:
    - {sysid: 1, type: quad_a, offset: [-2.0, 0.0, 0.0]}
    - {sysid: 2, type: quad_b, offset: [2.0, 0.0, 0.0]}
    - {sysid: 3, type: quad_a, offset: [-2.0, -2.0, 0.0]}
    - {sysid: 4, type: quad_b, offset: [2.0, -2.0, 0.0]}
target: [175.0, 175.0, 50.0]
