# Light gusty wind (half of gusty.yaml) for closed-loop runs (forces in N, world frame; torques in N m, body).
# Mean push of 0.75 N along +x (about 0.08 g on type A), two slow sinusoidal gust
# components and Dryden-like turbulence; every channel clipped to `bound`.
seed: 7
wind:
  mean: [0.75, -0.25, 0.0, 0.0, 0.0, 0.0]
  sinusoids:
    - {frequency: 0.2, amplitude: [0.5, 0.5, 0.25, 0.005, 0.005, 0.0025]}
    - {frequency: 0.7, amplitude: [0.25, 0.25, 0.15, 0.0025, 0.0025, 0.001]}
  gust_std: [0.25, 0.25, 0.15, 0.005, 0.005, 0.0025]
  gust_time_constant: 0.8
  bound: [2.0, 2.0, 1.0, 0.025, 0.025, 0.01]
sensor_noise:
  position: 0.0
  velocity: 0.0
  attitude: 0.0
  rate: 0.0
