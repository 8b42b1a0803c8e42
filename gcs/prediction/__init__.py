"""Learned and model-based prediction of each vehicle's closed-loop flight (paper section 3.3).

``datagen`` flies the simulated vehicles to make training data, ``networks`` holds the
paper's four models and the streaming CNN-LSTM, ``modelfile`` saves and loads them,
``training`` fits them, ``predictors`` is the batched rollout the planner calls and
``evaluation`` reproduces the paper's Tables 3-5.
"""

import os

# oneDNN, torch's kernels for the networks' convolutions and LSTMs, picks its instructions by the processor it runs
# on, and its AVX-512 kernels round differently from its AVX2 ones: a flight amplifies that, so that a recorded mission
# re-flown with them strays off its recording, even round the other side of an obstacle (docs/regression.md). Held to
# AVX2 (all x86-64 processors of the last decade have it) a mission flies the same on every such machine; a user's
# own ONEDNN_MAX_CPU_ISA wins. oneDNN reads it when it first runs a kernel, which no import here does.
os.environ.setdefault("ONEDNN_MAX_CPU_ISA", "AVX2")
