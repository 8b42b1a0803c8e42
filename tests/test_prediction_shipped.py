"""The trained models shipped in gcs/core/data/models/ still meet the paper's accuracy (its Table 5)."""

import pytest

from gcs.core.settings import GUSTY_WIND
from gcs.prediction.datagen import WIND_LEVELS, generate
from gcs.prediction.evaluation import closed_loop, draw_starts
from gcs.prediction.predictors import load_predictor
from gcs.vehicle.disturbance import Disturbances

BAR_M = 0.34  # m: 10 s open-loop MAE of the CNN-LSTM, the paper's Table 5 figure (0.3428 m) rounded down
SHIPPED = "cnn_lstm_stream"


@pytest.mark.slow
@pytest.mark.parametrize("vehicle_type", ["quad_a", "quad_b"])
def test_shipped_cnn_lstm_meets_the_10_s_rollout_bar(vehicle_type, types):
    vtype = types[vehicle_type]
    predictor = load_predictor(SHIPPED, [vtype])
    # held-out flights: a seed no training run used, in the training conditions (calm and light wind)
    test = generate(vtype, 8, 40.0, seed=777_001, disturbances=Disturbances.load(GUSTY_WIND),
                    wind_levels=WIND_LEVELS, dither=0.0, progress=False)
    starts = draw_starts(test, 48, 500, 10_000, seed=1)
    result = closed_loop(predictor, vtype, test, starts)
    assert result["diverged"] == 0
    assert result["mae_m"] <= BAR_M, result["mae_by_wind_level_m"]
