"""Learned and model-based prediction of each vehicle's closed-loop flight (paper section 3.3).

``datagen`` flies the simulated vehicles to make training data, ``networks`` holds the
paper's four models and the streaming CNN-LSTM, ``modelfile`` saves and loads them,
``training`` fits them, ``predictors`` is the batched rollout the planner calls and
``evaluation`` reproduces the paper's Tables 3-5.
"""
