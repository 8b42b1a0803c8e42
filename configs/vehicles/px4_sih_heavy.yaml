# px4_sih_heavy: written by gcs learn. From the logs: autostart (SYS_AUTOSTART, where they have it),
# airframe.drag_translational (the drag its tilt shows, times the template's mass) and the position
# limits where the vehicle saturated; the rest is px4_sih_quadx's.
# measured (p99.5): speed asked 7.74/flown 7.95, climb asked 1.92/flown 1.95, descent asked 1.06/flown 1.14, tilt flown 35.64
# drag 0.782 /s (explains 96.4% of the horizontal force)
name: px4_sih_heavy
description: learned by gcs learn from 208 s of flight in 1 log(s); what the logs
  do not show is px4_sih_quadx's
autostart: 10040
airframe:
  mass: 1.0
  arm_length: 0.2
  inertia:
  - 0.025
  - 0.025
  - 0.03
  rotor_inertia: 1.0e-05
  drag_translational:
  - 0.7823
  - 0.7823
  - 0.7823
  drag_rotational:
  - 0.025
  - 0.025
  - 0.025
  lift_coefficient: 5.0e-06
  torque_coefficient: 1.0e-07
motor:
  base_speed: 400.0
  speed_range: 600.0
position:
  surface_slope: 1.5
  reaching_gain: 4.0
  switching_gain: 0.5
  boundary_layer: 0.25
  max_velocity: 10.0
  max_acceleration: 5.0
  braking_acceleration: 3.0
  max_tilt_deg: 45.0
  max_climb_rate: 3.0
  max_descent_rate: 1.5
attitude:
  surface_slope: 12.0
  reaching_gain: 25.0
  switching_gain: 2.0
  boundary_layer: 0.5
  command_filter_bandwidth: 40.0
position_observer:
  enabled: true
  observer_gain: 14.0
  adaptation_gain: 100.0
  leakage: 0.05
  centres:
  - -8.0
  - -4.0
  - 0.0
  - 4.0
  - 8.0
  width: 4.0
attitude_observer:
  enabled: true
  observer_gain: 40.0
  adaptation_gain: 800.0
  leakage: 0.05
  centres:
  - -2.0
  - -1.0
  - 0.0
  - 1.0
  - 2.0
  width: 1.0
px4:
  drag_compensation: true
  acceleration_window: 0.2
  position_gain: 1.0
  integral_gain: 0.3
  formation_gain: 1.0
  lead: 0.0
