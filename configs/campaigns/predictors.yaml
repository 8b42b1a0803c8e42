# A training sweep: the CNN-LSTM of both paper vehicle types at two learning rates, two seeds each (8 trainings,
# each its own data flown from its seed, evaluated on held-out flights). Models land in models/KEY/ of the
# campaign's folder; copy the one you keep into a model folder (gcs --models DIR).
name: predictors
kind: training
vehicle_types: [quad_a, quad_b]
networks: [cnn_lstm]
data: {trajectories: 40, duration: 20, wind: gusty, wind_levels: [0.0, 0.5, 1.0]}
settings:
  - {epochs: 10, lr: 0.001}
  - {epochs: 10, lr: 0.0005}
seeds: 2
