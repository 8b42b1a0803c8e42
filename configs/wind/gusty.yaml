# Moderate gusty wind for closed-loop runs (forces in N, world frame; torques in N m, body).
# Mean push of 1.5 N along +x (about 0.15 g on type A), two slow sinusoidal gust
# components and Dryden-like turbulence; every channel clipped to `bound`.
seed: 7
wind:
  mean: [1.5, -0.5, 0.0, 0.0, 0.0, 0.0]
  sinusoids:
    - {frequency: 0.2, amplitude: [1.0, 1.0, 0.5, 0.01, 0.01, 0.005]}
    - {frequency: 0.7, amplitude: [0.5, 0.5, 0.3, 0.005, 0.005, 0.002]}
  gust_std: [0.5, 0.5, 0.3, 0.01, 0.01, 0.005]
  gust_time_constant: 0.8
  bound: [4.0, 4.0, 2.0, 0.05, 0.05, 0.02]
sensor_noise:
  position: 0.0
  velocity: 0.0
  attitude: 0.0
  rate: 0.0
