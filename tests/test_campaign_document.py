"""The campaign document (gcs.campaign.document): validated like a mission, expanded into the same tasks every time."""

from __future__ import annotations

import math

import pytest
import yaml

from gcs.campaign.document import CampaignError, load_campaign, parse_campaign
from gcs.campaign.report import mean_interval, wilson
from gcs.cli import main
from gcs.core.settings import GUSTY_WIND

GRID = {"name": "grid", "scenarios": [{"map_class": ["door", "forest"], "seeds": 3}, {"scenario": "paper"}],
        "winds": ["calm", "gusty", {"file": "gusty", "level": 0.5}], "methods": ["proposed", "mass-point"],
        "predictors": ["cnn_lstm_stream", "physics"], "seeds": 2}


def test_every_problem_of_a_document_is_reported_with_the_path_of_its_field():
    doc = {"name": "bad", "colour": "red", "seeds": 0, "sample": {"count": 0},
           "scenarios": [{"map_class": "doors"}, {"random_field": {"seeds": 2, "size": 10}}, {"maps": 3}],
           "methods": ["proposed", "warp"], "winds": ["calm", {"file": "gusty", "level": -1}]}
    with pytest.raises(CampaignError) as caught:
        parse_campaign(doc, "bad.yaml")
    errors = dict(caught.value.errors)
    assert set(errors) == {"colour", "seeds", "sample.count", "scenarios.0.map_class.0",
                           "scenarios.1.random_field.size", "scenarios.2", "methods.1", "winds.1.level"}
    assert "'door'" in errors["scenarios.0.map_class.0"] and "1 to 100000" in errors["seeds"]
    assert str(caught.value).startswith("bad.yaml: ")


def test_names_that_need_a_look_beyond_the_schema_are_refused_with_their_paths(tmp_path):
    doc = {"name": "names", "scenarios": [{"map_class": "door"}, {"scenario": "no_such_map"}],
           "winds": ["calm", str(tmp_path / "missing.yaml")], "types": [["quad_a", "quad_z", "quad_a", "quad_b"]]}
    with pytest.raises(CampaignError) as caught:
        parse_campaign(doc)
    errors = dict(caught.value.errors)
    assert set(errors) == {"scenarios.1.scenario", "winds.1.file", "types.0.1"}
    assert "no_such_map" in errors["scenarios.1.scenario"] and "quad_z" in errors["types.0.1"]
    assert "missing.yaml" in errors["winds.1.file"]


def test_a_training_setting_gcs_train_does_not_have_and_flights_too_short_to_test_on_are_refused():
    with pytest.raises(CampaignError) as caught:
        parse_campaign({"name": "t", "kind": "training", "vehicle_types": ["quad_a", "nope"],
                        "settings": [{"epochs": 2}, {"epoch": 2}], "data": {"duration": 10}})
    assert {p for p, _ in caught.value.errors} == {"vehicle_types.1", "settings.1.epoch", "data.duration"}


def test_the_grid_is_every_combination_and_a_fixed_predictor_method_is_not_multiplied_by_predictors():
    _, tasks = parse_campaign(GRID)
    maps, winds, seeds = 2 * 3 + 1, 3, 2
    assert len(tasks) == maps * winds * seeds * (2 + 1)  # proposed x 2 predictors, mass-point flies its own
    assert len({t.key for t in tasks}) == len(tasks)
    mass = [t.params for t in tasks if t.params["method"] == "mass-point"]
    assert {p["predictor"] for p in mass} == {"mass_point"} and len(mass) == maps * winds * seeds
    assert {p["wind"] for p in mass} == {"calm", "gusty", "gustyx0.5"}
    half = next(p for p in mass if p["wind"] == "gustyx0.5")["disturbances"]
    full = yaml.safe_load(GUSTY_WIND.read_text())["wind"]
    assert half["wind"]["mean"] == [0.5 * v for v in full["mean"]]
    assert {p["class"] for p in mass} == {"door", "forest", "paper"}


def test_the_same_document_gives_the_same_keys_and_an_edit_changes_only_what_it_touches(tmp_path):
    _, tasks = parse_campaign(GRID)
    _, again = parse_campaign(GRID)
    assert [t.key for t in tasks] == [t.key for t in again]
    _, more = parse_campaign(GRID | {"seeds": 3})
    assert {t.key for t in tasks} < {t.key for t in more}
    file = tmp_path / "grid.yaml"
    file.write_text(yaml.safe_dump(GRID))
    assert [t.key for t in load_campaign(file)[1]] == [t.key for t in tasks]


def test_a_sample_is_a_seeded_subset_in_the_grids_order():
    _, grid = parse_campaign(GRID)
    _, sample = parse_campaign(GRID | {"sample": {"count": 20, "seed": 3}})
    _, same = parse_campaign(GRID | {"sample": {"count": 20, "seed": 3}})
    _, other = parse_campaign(GRID | {"sample": {"count": 20, "seed": 4}})
    order = {t.key: k for k, t in enumerate(grid)}
    assert len(sample) == 20 and [t.key for t in sample] == [t.key for t in same]
    assert [order[t.key] for t in sample] == sorted(order[t.key] for t in sample)
    assert {t.key for t in sample} != {t.key for t in other}


def test_the_packaged_clutter_campaign_is_200_missions_over_every_class():
    _, tasks = load_campaign("clutter")
    assert len(tasks) == 200
    assert {t.params["class"] for t in tasks} == {"door", "window", "forest", "trap", "start_near", "climb",
                                                   "overhang", "corridor"}
    assert {(t.params["wind"], t.params["method"]) for t in tasks} == {
        (w, m) for w in ("calm", "gusty") for m in ("proposed", "mass-point")}


def test_gcs_campaign_refuses_an_invalid_document_naming_every_field_and_runs_nothing(tmp_path, capsys):
    doc = tmp_path / "bad.yaml"
    doc.write_text(yaml.safe_dump({"name": "bad", "scenarios": [{"map_class": "door"}], "methods": ["warp"],
                                   "winds": ["nowhere"]}))
    assert main(["campaign", str(doc), "--out", str(tmp_path / "out"), "--engine", "processes"]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml: 1 problem" in err and "methods.0" in err
    doc.write_text(yaml.safe_dump({"name": "bad", "scenarios": [{"map_class": "door"}], "winds": ["nowhere"]}))
    assert main(["campaign", str(doc), "--out", str(tmp_path / "out"), "--engine", "processes"]) == 2
    assert "winds.0.file" in capsys.readouterr().err
    assert not (tmp_path / "out" / "results.sqlite").exists()


def test_a_pass_rates_interval_is_wilsons_and_a_means_is_students():
    low, high = wilson(0, 10)  # Wilson's interval is not empty at 0 passes: (0, z^2 / (n + z^2))
    assert low == 0.0 and high == pytest.approx(1.959964**2 / (10 + 1.959964**2), rel=1e-6)
    assert all(wilson(n, n)[1] == 1.0 and wilson(0, n)[0] == 0.0 for n in range(1, 500))  # round-off kept out
    low, high = wilson(50, 100)
    assert (low, high) == pytest.approx((0.4038, 0.5962), abs=1e-4)  # the textbook figure for 50 / 100
    s = mean_interval([1.0, 2.0, 3.0, float("nan"), None])
    assert s["n"] == 3 and s["mean"] == 2.0
    assert s["ci_high"] - 2.0 == pytest.approx(4.302653 * 1.0 / math.sqrt(3), rel=1e-6)  # t(0.975, 2) = 4.3027
