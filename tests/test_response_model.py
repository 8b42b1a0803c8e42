"""The closed-loop response model (gcs.prediction.response): fitted, it recovers a known response, and on a
PX4 SIH vehicle's own flight it predicts held-out seconds far better than the point mass and the physics model."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from gcs.core.vehicle_types import load_vehicle_type, load_vehicle_types
from gcs.logs import read_log
from gcs.logs.flight import Segment
from gcs.prediction.predictors import load_predictor, model_path
from gcs.prediction.response import AxisResponse, ResponseModel, ResponseModelError, Windows, fit, split
from gcs.vehicle.dynamics import DT

TLOG = Path(__file__).parent / "logs" / "px4_sih_paper.tlog.gz"
STEP = 0.01
TRUTH = ResponseModel("synthetic", STEP, AxisResponse(1.2, 2.5, 0.8, 0.15, 0.2, 0.0),
                      AxisResponse(1.5, 4.0, 0.5, 0.08, 0.3, 0.4), a_max=4.0)


def _synthetic_flight(seed: int, seconds: float = 60.0, truth: ResponseModel = TRUTH, climbs: bool = True) -> Segment:
    """A model (TRUTH) flown along a smooth random path (sums of sines, up to ~6 m/s and ~4 m/s^2); level flight
    with ``climbs=False``."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds / STEP) + 1) * STEP
    w, phase, amp = rng.uniform(0.1, 0.6, (3, 3)), rng.uniform(0, 2 * np.pi, (3, 3)), rng.uniform(2, 8, (3, 3))
    amp[2] *= 1 / 3 if climbs else 0
    arg = w[None] * t[:, None, None] + phase[None]
    ref_p = (amp * np.sin(arg)).sum(-1)
    ref_v = (amp * w * np.cos(arg)).sum(-1)
    ref_a = -(amp * w ** 2 * np.sin(arg)).sum(-1)
    p, v = truth.rollout(ref_p[:1], ref_v[:1], np.zeros((1, 3)), ref_p[None], ref_v[None], ref_a[None])
    p = np.concatenate([ref_p[:1], p[0, :-1]])
    v = np.concatenate([ref_v[:1], v[0, :-1]])
    zero = np.zeros_like(p)
    return Segment("synthetic", 1, None, STEP, t, p, v, zero, ref_p, ref_v, ref_a)


@pytest.mark.slow
def test_a_fit_recovers_a_known_response():
    model = fit([_synthetic_flight(1), _synthetic_flight(2)], "synthetic")
    # each rollout starts at the 0.1 s mean acceleration (what a live vehicle gives), not the model's own: that
    # moves the parameters by up to 9 % (measured), along directions the positions hardly see
    for axis in ("horizontal", "vertical"):
        got, want = getattr(model, axis), getattr(TRUTH, axis)
        for name in ("k_p", "k_v", "k_a", "tau", "drag", "bias"):
            assert getattr(got, name) == pytest.approx(getattr(want, name), rel=0.12, abs=0.01), (axis, name)
    held_out = Windows.cut([_synthetic_flight(3)], round(10 / STEP), 100)
    assert held_out.errors(model).max() < 0.005  # m after 10 s on a flight it was not fitted to (measured 0.6 mm)
    assert model.record["rollouts"] > 400 and model.record["rms_position_error_m"] < 0.002


@pytest.mark.slow
def test_fine_tuning_learns_what_a_few_seconds_of_a_changed_vehicle_say_and_keeps_the_rest():
    """A vehicle like TRUTH with half again its drag and a slower climb: 20 s of level flight fine-tune TRUTH's
    fitted model. They say nothing of the vertical axis, which a fit from scratch must guess and the fine-tune
    keeps from the earlier flights; a held-out flight that climbs tells them apart."""
    prior = fit([_synthetic_flight(1), _synthetic_flight(2)], "synthetic")
    changed = dataclasses.replace(TRUTH, horizontal=dataclasses.replace(TRUTH.horizontal, drag=0.3))
    level = [_synthetic_flight(6, 20.0, changed, climbs=False)]
    tuned, scratch = fit(level, "changed", prior=prior), fit(level, "changed")
    held_out = Windows.cut([_synthetic_flight(7, 30.0, changed)], round(10 / STEP), 100)
    error = {name: held_out.errors(m).mean() for name, m in (("prior", prior), ("tuned", tuned),
                                                             ("scratch", scratch))}
    assert error["tuned"] < 0.5 * min(error["prior"], error["scratch"]), error
    assert tuned.record["fine_tuned_from"]["seconds"] == 120.0 and len(tuned.information) == 12
    with pytest.raises(ResponseModelError, match="no fitting information to fine-tune from"):
        fit(level, "changed", prior=TRUTH)


@pytest.mark.slow
def test_on_px4_the_response_beats_the_point_mass_and_the_physics_model_on_held_out_seconds():
    """Fitted on the first 24 s of the vehicle's offboard flight, tested on 1 s rollouts from the rest."""
    [first], [rest] = split(read_log(TLOG)[0].segments(STEP), held_out=0.37)
    assert 23 < first.duration < 25 and rest.t[0] > first.t[-1]
    model = fit([first], "px4_sih_quadx")
    w = Windows.cut([rest], round(1.0 / STEP), 10)
    response = w.errors(model).mean()
    types = load_vehicle_types()
    others = {name: w.predictor_errors(load_predictor(name, [types[vtype]]), types[vtype], STEP).mean()
              for name, vtype in (("mass_point", "px4_sih_quadx"), ("physics", "quad_a"))}
    # measured: response 0.27 m, point mass 0.84 m, physics 0.93 m (means over 130 rollouts); the bar is half
    assert response <= 0.5 * min(others.values()), (response, others)


def test_the_planners_response_predictor_flies_each_type_by_its_own_model(tmp_path):
    """load_predictor("response") reads <type>_response.json per type; a model of another type or step is refused."""
    other = dataclasses.replace(TRUTH, vehicle_type="quad_b", horizontal=AxisResponse(0.5, 1.0, 0.0, 0.5, 0.0, 0.0))
    types = load_vehicle_types()
    for m in (dataclasses.replace(TRUTH, vehicle_type="quad_a"), other):
        m.save(tmp_path / f"{m.vehicle_type}_response.json")
    predictor = load_predictor("response", [types["quad_a"], types["quad_b"]], models_dir=tmp_path)
    assert predictor.history_length == 11  # 0.1 s of history: the start's acceleration
    flight = _synthetic_flight(4, seconds=5.0)
    history = np.zeros((2, 11, 12))
    history[:, :, :3], history[:, :, 3:6] = flight.position[:11], flight.velocity[:11]
    refs = [np.repeat(r[None, 10:20], 2, axis=0).repeat(round(STEP / DT), axis=1)
            for r in (flight.ref_position, flight.ref_velocity, flight.ref_acceleration)]
    out = predictor.rollout(history, [types["quad_a"], types["quad_b"]], refs[0], refs[1], None, refs[2])
    assert out.shape == (2, 10, 12)
    a0 = (flight.velocity[10] - flight.velocity[0]) / 0.1
    sent = 10 + np.minimum(np.arange(10) + 1, 9)  # each setpoint the plan half a 50 Hz period ahead: 10 ms later
    for row, m in enumerate((TRUTH, other)):
        want, _ = m.rollout(flight.position[10:11], flight.velocity[10:11], a0[None], flight.ref_position[None, sent],
                            flight.ref_velocity[None, sent], flight.ref_acceleration[None, sent])
        assert np.allclose(out[row, :, :3], want[0])  # each vehicle by its own type's model
    assert not np.allclose(out[0, :, :3], out[1, :, :3])
    (tmp_path / "quad_a_response.json").write_text((tmp_path / "quad_b_response.json").read_text())
    with pytest.raises(ResponseModelError, match="the response model for 'quad_b' cannot predict 'quad_a'"):
        load_predictor("response", [types["quad_a"]], models_dir=tmp_path)
    with pytest.raises(ResponseModelError, match="steps 10 ms, the planner predicts every 20 ms"):
        load_predictor("response", [types["quad_b"]], models_dir=tmp_path, step=0.02)


def test_a_px4_vehicles_plan_is_shaped_as_its_stream_will_send_it(tmp_path):
    """px4_sih_quadx's stream adds its drag to the acceleration and its own loop to the velocity: its response model
    is asked about those setpoints, since those are what it was learned from."""
    from gcs.core.setpoints import CORRECTION_LIMIT, Shaping

    vtype = load_vehicle_types()["px4_sih_quadx"]
    dataclasses.replace(TRUTH, vehicle_type=vtype.name).save(tmp_path / f"{vtype.name}_response.json")
    predictor = load_predictor("response", [vtype], models_dir=tmp_path)
    flight = _synthetic_flight(5, seconds=5.0)
    history = np.zeros((1, 11, 12))
    history[0, :, :3], history[0, :, 3:6] = flight.position[:11] + [0.5, 0, 0], flight.velocity[:11]  # off the plan
    refs = [r[None, 10:20].repeat(round(STEP / DT), axis=1)
            for r in (flight.ref_position, flight.ref_velocity, flight.ref_acceleration)]
    out = predictor.rollout(history, [vtype], refs[0], refs[1], None, refs[2])
    shaping, sent = Shaping.of(vtype), 10 + np.minimum(np.arange(10) + 1, 9)
    assert shaping.position_gain == 1.0 and max(shaping.drag) > 0
    a0 = (history[0, -1, 3:6] - history[0, 0, 3:6]) / 0.1
    args = (history[0, -1:, :3], history[0, -1:, 3:6], a0[None], flight.ref_position[None, sent],
            flight.ref_velocity[None, sent])
    shaped, _ = TRUTH.rollout(*args, flight.ref_acceleration[None, sent] + np.array(shaping.drag)
                              * flight.ref_velocity[None, sent], plan=flight.ref_position[None, 10:20],
                              correction=(shaping.position_gain, CORRECTION_LIMIT))
    raw, _ = TRUTH.rollout(*args, flight.ref_acceleration[None, sent])
    # (0.8 mm apart after 100 ms: the lag holds most of the difference back; allclose resolves 0.04 mm here)
    assert np.allclose(out[0, :, :3], shaped[0]) and np.abs(shaped - raw).max() > 5e-4


def test_a_response_model_file_round_trips_and_a_wrong_one_is_refused(tmp_path):
    path = tmp_path / "synthetic_response.json"
    TRUTH.save(path)
    assert ResponseModel.load(path) == TRUTH
    path.write_text('{"format": "formation-gcs-predictor/1"}')
    with pytest.raises(ResponseModelError, match="not a response model"):
        ResponseModel.load(path)
    path.write_text('{"format": "formation-gcs-response/1", "step": 0.01}')
    with pytest.raises(ResponseModelError, match="not a readable response model"):
        ResponseModel.load(path)
    with pytest.raises(ResponseModelError, match="no segment is longer than 1000 steps"):
        Windows.cut([_synthetic_flight(1, seconds=5.0)], 1000, 1)


@pytest.mark.slow
def test_gcs_learn_writes_a_model_with_its_held_out_record(tmp_path, capsys):
    from gcs.cli import main

    out, type_out = tmp_path / "px4_sih_quadx_response.json", tmp_path / "px4_sih_quadx.yaml"
    assert main(["learn", f"{TLOG}@2", "--type", "px4_sih_quadx", "--hold-out", "0.37", "--out", str(out),
                 "--type-out", str(type_out), "--epochs", "1", "1"]) == 0  # LOG@2: vehicle 2 of the log
    model = ResponseModel.load(out)
    assert model.vehicle_type == "px4_sih_quadx" and model.record["sources"] == [str(TLOG)]
    assert model.record["airframe"] is None  # this log has no SYS_AUTOSTART (the station asks for it since)
    # the type file: the template's airframe, the drag the log's tilt shows (PX4 SIH's SIH_KDV / SIH_MASS is 1 /s;
    # 0.99-1.01 from three whole flights: 5 % for this 38 s piece), the template's limits where PX4 flew what it was
    # asked (the paper mission asks 7.7 m/s of a 12 m/s PX4: nowhere near saturation)
    learned, stock = load_vehicle_type(type_out), load_vehicle_types()["px4_sih_quadx"]
    assert learned.autostart == 10040
    assert learned.airframe.drag_translational == pytest.approx([1.0] * 3, abs=0.05)
    assert learned.position == stock.position and learned.px4 == stock.px4
    held_out = model.record["held_out"]
    assert held_out["response (px4_sih_quadx)"]["1"] <= 0.5 * min(held_out["mass_point (px4_sih_quadx)"]["1"],
                                                                   held_out["physics (quad_a)"]["1"])
    assert all(list(row) == ["0.1", "1", "10"] for row in held_out.values())  # the held-out 14 s hold 10 s rollouts
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "on the last 37% of each segment" in printed and f"wrote {type_out}" in printed
    # the streaming CNN-LSTM was trained on top and kept only where it is clearly better, and then it flies too
    kept = out.with_suffix(".pt").exists()
    assert kept == (model.network == out.with_suffix(".pt").name) == ("network on top of the response" in printed)
    assert kept or "is not clearly better than the response model" in printed
    assert ("response+cnn_lstm_stream (px4_sih_quadx)" in held_out) == kept


def test_a_response_model_of_another_airframe_is_refused(tmp_path, types):
    """A model learned from airframe 10040's logs, asked to predict a type that flies airframe 4001."""
    model = ResponseModel.load(model_path(None, "px4_sih_quadx", "response"))
    other = types["px4_sih_quadx"].model_copy(update={"name": "x500", "autostart": 4001})
    dataclasses.replace(model, vehicle_type="x500", record=model.record | {"airframe": 10040}).save(
        tmp_path / "x500_response.json")
    with pytest.raises(ResponseModelError, match=r"learned from the logs of airframe 10040 \(SYS_AUTOSTART\), but "
                       "vehicle type x500 is airframe 4001"):
        load_predictor("response", [other], tmp_path)


def test_a_fit_refuses_logs_of_two_airframes():
    a, b = _synthetic_flight(1, seconds=10.0), _synthetic_flight(2, seconds=10.0)
    with pytest.raises(ResponseModelError, match=r"airframes \(SYS_AUTOSTART 4001 in b.tlog, SYS_AUTOSTART 10040"):
        fit([dataclasses.replace(a, airframe=10040), dataclasses.replace(b, airframe=4001, source="b.tlog")], "x")


@pytest.mark.slow
def test_evaluate_predictors_on_a_logged_flight_prints_tables_4_and_5_and_plots_them(tmp_path, capsys):
    """The shipped PX4 SIH response model against the point mass and quad_a's physics on a logged PX4 flight it was
    not fitted to: Table 4's horizons up to 10 s, Table 5's 10 s rollouts, the JSON and the plot."""
    from gcs.cli import main

    out, plot = tmp_path / "logs.json", tmp_path / "logs.png"
    assert main(["evaluate-predictors", "--data", str(TLOG), "--vehicle-types", "px4_sih_quadx", "--predictors",
                 "response", "mass_point", "physics", "--rollouts", "24", "--json", str(out), "--plot", str(plot)]) == 0
    rows = json.loads(out.read_text())["px4_sih_quadx"]
    assert list(rows) == ["response (px4_sih_quadx)", "mass_point (px4_sih_quadx)", "physics (quad_a)"]
    for name, row in rows.items():
        assert list(row["horizons"]) == ["0.1", "0.5", "1", "5", "10"]
        assert all(h["rollouts"] == 24 and h["diverged"] == 0 for h in row["horizons"].values()), name
        errors = [h["mae_m"] for h in row["horizons"].values()]
        assert errors == sorted(errors), name  # further ahead, further off (measured 0.03 -> 1.6 m)
    response, others = rows["response (px4_sih_quadx)"], [rows["mass_point (px4_sih_quadx)"], rows["physics (quad_a)"]]
    for h in ("1", "10"):  # the bar: at most half of either model's error (measured 0.23 vs 0.86-0.91 m at 1 s)
        assert response["horizons"][h]["mae_m"] <= 0.5 * min(o["horizons"][h]["mae_m"] for o in others), h
    assert response["closed_loop"]["mae_m"] <= 0.5 * min(o["closed_loop"]["mae_m"] for o in others)
    assert plot.stat().st_size > 20_000
    printed = capsys.readouterr().out
    assert "Table 4: mean error (m) after each horizon" in printed and "response (px4_sih_quadx)" in printed


def test_evaluate_predictors_refuses_logs_without_one_type_or_mixed_with_simulated_data(tmp_path, capsys):
    from gcs.cli import main

    assert main(["evaluate-predictors", "--data", str(TLOG)]) == 2
    assert "logged flights are of one vehicle type: name it, --vehicle-types TYPE" in capsys.readouterr().err
    assert main(["evaluate-predictors", "--data", str(TLOG), str(tmp_path / "a.npz"), "--vehicle-types",
                 "px4_sih_quadx"]) == 2
    assert f"--data mixes flight logs with other files ({tmp_path / 'a.npz'})" in capsys.readouterr().err
    assert main(["evaluate-predictors", "--data", str(TLOG), "--vehicle-types", "px4_sih_quadx", "--sysid", "9"]) == 2
    assert "no offboard segment of vehicle(s) 9 of 10 ms steps in 1 log(s)" in capsys.readouterr().err
    assert main(["learn", f"{TLOG}@7,9", "--type", "px4_sih_quadx", "--out", str(tmp_path / "x.json")]) == 2
    assert "no offboard segment of vehicle(s) 7, 9 of 10 ms steps in 1 log(s)" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
