# Type A of Qian et al., Drones 2025 (UAV1 and UAV3): airframe from paper section 2.1.
# Units: SI. Every controller and observer gain of the type lives here; see
# gcs/core/vehicle_types.py for the meaning of each field.
name: quad_a
description: Light quadrotor, 1.02 kg (paper type A, Net1)
autostart: 4901  # PX4 SYS_AUTOSTART of this type's airframes (this project's id; PX4 numbers quadrotor-X airframes 4000-4999): set yours
airframe:
  mass: 1.02
  arm_length: 0.23
  inertia: [0.0075, 0.0075, 0.013]
  rotor_inertia: 6.0e-5
  drag_translational: [0.01, 0.01, 0.01]
  drag_rotational: [0.012, 0.012, 0.012]
  lift_coefficient: 6.0e-5
  torque_coefficient: 7.5e-7
# The paper gives no motor constants. Hover needs 204.1 rad/s; with w = 250 sigma + 80
# hover sits at throttle 0.496 and full throttle gives (330/204.1)^2 = 2.61 g, enough for
# the 5 m/s^2 acceleration limit on every axis at once (1.59 g) plus attitude authority.
motor:
  base_speed: 80.0
  speed_range: 250.0
position:
  surface_slope: 1.5        # 1/s: error pole of the sliding surface
  reaching_gain: 4.0        # 1/s: velocity-error pole, ~3x the surface pole
  switching_gain: 0.5       # m/s^2: robust term for what the observer has not caught
  boundary_layer: 0.25      # m/s: tanh width, keeps the robust term chatter-free
  max_velocity: 10.0        # paper's control-model limit, per axis
  max_acceleration: 5.0     # paper's control-model limit, per axis
  braking_acceleration: 3.0 # approach profile: far from the target, v = sqrt(2 a e)
  max_tilt_deg: 40.0
attitude:
  surface_slope: 12.0       # 1/s: ~8x faster than the position surface
  reaching_gain: 25.0
  switching_gain: 2.0       # rad/s^2
  boundary_layer: 0.5       # rad/s
  command_filter_bandwidth: 40.0  # rad/s: smooths desired roll/pitch and gives their rates
position_observer:
  enabled: true
  observer_gain: 14.0       # with adaptation_gain 100: poles of s^2 + 14 s + 100 (10 rad/s, zeta 0.7)
  adaptation_gain: 100.0
  leakage: 0.05
  centres: [-8.0, -4.0, 0.0, 4.0, 8.0]   # m/s, over the channel's velocity
  width: 4.0
attitude_observer:
  enabled: true
  observer_gain: 40.0       # with adaptation_gain 800: 28 rad/s, zeta 0.7
  adaptation_gain: 800.0
  leakage: 0.05
  centres: [-2.0, -1.0, 0.0, 1.0, 2.0]   # rad/s, over the channel's Euler rate
  width: 1.0
