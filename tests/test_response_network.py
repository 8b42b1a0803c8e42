"""The network on top of a learned response (gcs.prediction.response_network): untrained it is the response model,
trained it learns what the model's shape cannot say, and its file is refused where it would correct the wrong
thing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gcs.core.vehicle_types import load_vehicle_types
from gcs.prediction.predictors import load_predictor
from gcs.prediction.response import ResponseModelError, Windows, fit
from gcs.prediction.response_network import (
    SCHEDULE,
    LearnedResponse,
    NetworkTraining,
    ResponseNetwork,
    train_network,
)
from tests.test_response_model import STEP, TRUTH, _synthetic_flight

ONE_WAY_DRAG = 0.4  # 1/s of extra drag moving east, north or up, none the other way


class _LopsidedVehicle:
    """TRUTH with drag on one side only (a body that is blunt at the front): what no response model's numbers can
    say, as they are the same either way."""

    def rollout(self, p, v, a, ref_pos, ref_vel, ref_acc):
        loop = TRUTH.loop()
        positions, velocities = np.empty(ref_pos.shape), np.empty(ref_pos.shape)
        for k in range(ref_pos.shape[1]):
            a = a + loop.gain * (loop.command(p, v, ref_pos[:, k], ref_vel[:, k], ref_acc[:, k]) - loop.drag * v - a)
            a = a - ONE_WAY_DRAG * np.maximum(v, 0.0)
            p, v = p + loop.dt * v + 0.5 * loop.dt ** 2 * a, v + loop.dt * a
            positions[:, k], velocities[:, k] = p, v
        return positions, velocities


def _flight(seed: int, seconds: float = 60.0):
    return dataclasses.replace(_synthetic_flight(seed, seconds, _LopsidedVehicle()), source=f"lopsided{seed}.tlog")


def _stage(epochs: int) -> tuple[NetworkTraining]:
    """One stage of 1 s rollouts (the schedule's first, shortened for a test)."""
    return (dataclasses.replace(SCHEDULE[0], epochs=epochs),)


def test_an_untrained_network_flies_exactly_the_response_model():
    """Its output layer starts at zero: the torch rollout is the numpy one (station loop included), to float32."""
    flight = _synthetic_flight(1, 20.0)
    net = train_network(TRUTH, [flight], [_synthetic_flight(2, 20.0)], stages=_stage(0), progress=False)
    w = Windows.cut([_synthetic_flight(3, 20.0)], round(10 / STEP), 200)
    plan = w.ref_pos + 0.3
    nominal = TRUTH.rollout(w.p, w.v, w.a, w.ref_pos, w.ref_vel, w.ref_acc, plan, (1.0, 2.0))
    corrected = LearnedResponse(TRUTH, net).rollout(w.p, w.v, w.a, w.ref_pos, w.ref_vel, w.ref_acc, plan, (1.0, 2.0))
    # float32 over 1000 steps of positions up to ~25 m: 1e-7 relative per step, measured 2e-5 m
    np.testing.assert_allclose(corrected[0], nominal[0], atol=1e-3)
    np.testing.assert_allclose(corrected[1], nominal[1], atol=1e-3)


@pytest.fixture(scope="module")
def drag_learned():
    """A response fitted to the lopsided vehicle and a streaming CNN-LSTM trained on top (1 s rollouts, 2 epochs)."""
    train = [_flight(1), _flight(2)]
    model = dataclasses.replace(fit(train, "px4_sih_quadx"), vehicle_type="px4_sih_quadx")
    net = train_network(model, train, [_flight(3, 30.0)], stages=_stage(2), progress=False)
    return model, net


@pytest.fixture(scope="module")
def drag_glance():
    """The same, trained for one epoch on one 20 s flight: a network that changes the rollout, and no more."""
    flight = _flight(1, 20.0)
    model = dataclasses.replace(fit([flight], "px4_sih_quadx"), vehicle_type="px4_sih_quadx")
    return model, train_network(model, [flight], [_flight(3, 20.0)], stages=_stage(1), progress=False)


@pytest.mark.slow
def test_the_network_learns_what_the_response_models_shape_cannot_say(drag_learned):
    model, net = drag_learned
    held_out = Windows.cut([_flight(4, 40.0)], round(1.0 / STEP), 50)
    nominal = held_out.errors(model).mean()
    corrected = held_out.errors(LearnedResponse(model, net)).mean()
    # measured: 0.147 m -> 0.135 m after 1 s on a flight neither saw, 0.106 -> 0.083 m on the flight its epoch was
    # chosen on (one epoch, to keep the test short; more would gain more): the bars are half of each
    assert corrected < 0.96 * nominal, (nominal, corrected)
    assert net.record["held_out_m"] < 0.9 * net.record["response_only_held_out_m"]
    assert net.record["gain_m"] > 2 * net.record["gain_se_m"]  # what gcs learn keeps a network for
    [stage] = net.record["stages"]
    assert [e["epoch"] for e in stage["epochs"]] == [0, 1, 2] and stage["window_s"] == 1.0


def test_the_planner_flies_a_type_with_its_network_and_a_stale_or_foreign_one_is_refused(drag_glance, tmp_path):
    model, net = drag_glance
    quadx = load_vehicle_types()["px4_sih_quadx"]
    net.save(tmp_path / "px4_sih_quadx_response.pt")
    dataclasses.replace(model, network="px4_sih_quadx_response.pt").save(tmp_path / "px4_sih_quadx_response.json")
    predictor = load_predictor("response", [quadx], tmp_path)
    learned = predictor.models["px4_sih_quadx"]
    assert learned.network is not None and learned.name == "response+cnn_lstm_stream"
    history = np.zeros((2, predictor.history_length, 12))
    history[:, :, 3] = 5.0  # flying 5 m/s east, asked to hold its position: the two disagree by the drag they know
    ref = np.zeros((2, 2000, 3))
    with_net = predictor.rollout(history, [quadx] * 2, ref)
    without = load_predictor("response", [quadx], _without_network(model, tmp_path)).rollout(history, [quadx] * 2,
                                                                                             ref)
    assert np.isfinite(with_net).all() and np.abs(with_net[:, :, :3] - without[:, :, :3]).max() > 0.01

    dragged = dataclasses.replace(model.horizontal, drag=model.horizontal.drag + 0.1)
    stale = dataclasses.replace(model, horizontal=dragged, network="px4_sih_quadx_response.pt")
    stale.save(tmp_path / "px4_sih_quadx_response.json")
    with pytest.raises(ResponseModelError, match="trained on top of other response numbers"):
        LearnedResponse.load(tmp_path / "px4_sih_quadx_response.json")
    foreign = dataclasses.replace(model, vehicle_type="x500", network="px4_sih_quadx_response.pt")
    foreign.save(tmp_path / "x500_response.json")
    with pytest.raises(ResponseModelError, match="corrects the response of 'px4_sih_quadx', not 'x500'"):
        LearnedResponse.load(tmp_path / "x500_response.json")
    dataclasses.replace(model, network="gone.pt").save(tmp_path / "lost.json")
    with pytest.raises(ResponseModelError, match=r"names the network .*gone\.pt, which does not exist"):
        LearnedResponse.load(tmp_path / "lost.json")
    (tmp_path / "broken.pt").write_bytes(b"not a network")
    with pytest.raises(ResponseModelError, match="not a readable response network"):
        ResponseNetwork.load(tmp_path / "broken.pt", model)


def _without_network(model, tmp_path):
    bare = tmp_path / "bare"
    bare.mkdir()
    model.save(bare / "px4_sih_quadx_response.json")
    return bare
