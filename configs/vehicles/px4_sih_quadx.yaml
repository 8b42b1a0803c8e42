# PX4's SIH quadrotor (airframe 10040 sihsim_quadx), flown by PX4's own multicopter controllers with its
# stock parameters. The airframe is PX4's simulated one (SIH_* parameters: 1 kg, 0.2 m arms, 5 N and
# 0.1 N m per rotor at full throttle, linear drag of 1 N s/m on every axis); the sliding-mode fields
# below are this project's model of the vehicle for the planner's predictors and sim_bridge, not PX4's.
# Limits follow what PX4 flies: MPC_TILTMAX_AIR 45 deg, MPC_XY_VEL_MAX 12 m/s, MPC_Z_VEL_MAX_UP 3 m/s.
name: px4_sih_quadx
description: PX4 SIH quadrotor X (SYS_AUTOSTART 10040), PX4's stock multicopter controllers
autostart: 10040
airframe:
  mass: 1.0                              # SIH_MASS
  arm_length: 0.2                        # SIH_L_ROLL, SIH_L_PITCH
  inertia: [0.025, 0.025, 0.03]          # SIH_IXX, SIH_IYY, SIH_IZZ
  rotor_inertia: 1.0e-5
  drag_translational: [1.0, 1.0, 1.0]    # SIH_KDV
  drag_rotational: [0.025, 0.025, 0.025] # SIH_KDW
  lift_coefficient: 5.0e-6               # 5 N (SIH_T_MAX) at 1000 rad/s
  torque_coefficient: 1.0e-7             # 0.1 N m (SIH_Q_MAX) at 1000 rad/s
# w = 600 sigma + 400: full throttle 1000 rad/s (5 N a rotor, 2.04 g in all), hover at throttle 0.5
# (MPC_THR_HOVER), as SIH's linear thrust map has it.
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
  max_tilt_deg: 45.0                     # MPC_TILTMAX_AIR
  max_climb_rate: 3.0                    # MPC_Z_VEL_MAX_UP
  max_descent_rate: 1.5                  # MPC_Z_VEL_MAX_DN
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
  centres: [-8.0, -4.0, 0.0, 4.0, 8.0]
  width: 4.0
attitude_observer:
  enabled: true
  observer_gain: 40.0
  adaptation_gain: 800.0
  leakage: 0.05
  centres: [-2.0, -1.0, 0.0, 1.0, 2.0]
  width: 1.0
px4:  # PX4 flies it: its drag goes into the acceleration feed-forward, averaged over 0.2 s
  drag_compensation: true
  acceleration_window: 0.2
  lead: 0.0  # s: over loopback; a telemetry radio's latency is worth leading by
  position_gain: 1.0
  integral_gain: 0.3
  formation_gain: 1.0  # /s on the part of its distance from the plan the other vehicles do not share
