"""Formation trajectory planning (paper sections 3.2-3.5): scenario, map, APF, costs, MOPSO, planner."""
