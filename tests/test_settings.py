"""The settings object: the user's folders searched before the packaged defaults, from a file, the environment
and the command line, each validated; the CLI's scenario overrides validated as a file is."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import yaml

from gcs import cli
from gcs.core.settings import CONFIGS, MODELS, PAPER_SCENARIO, Settings, configure, settings
from gcs.core.vehicle_types import load_vehicle_types
from gcs.prediction.predictors import model_path

ENV = ("FORMATION_GCS_VEHICLE_TYPES", "FORMATION_GCS_SCENARIOS", "FORMATION_GCS_MODELS", "FORMATION_GCS_SETTINGS")


@pytest.fixture(autouse=True)
def clean_environment(monkeypatch, tmp_path):
    """No settings from the machine running the tests. Set before deleted: monkeypatch records a variable
    only when it exists, and so also undoes what configure() writes into the environment."""
    for name in ENV:
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "no-config"))


def _own_type(folder, name="quad_c", mass=None):
    """A user's vehicle type: the packaged quad_a under another name (and mass)."""
    doc = yaml.safe_load((CONFIGS / "vehicles" / "quad_a.yaml").read_text())
    doc["name"] = name
    if mass is not None:
        doc["airframe"]["mass"] = mass
    folder.mkdir(exist_ok=True)
    (folder / f"{name}.yaml").write_text(yaml.safe_dump(doc))
    return doc


def test_the_checkouts_configs_and_models_are_the_packaged_ones():
    root = Path(__file__).resolve().parents[1]  # the editable install maps gcs.configs to configs/
    assert (CONFIGS.resolve(), MODELS.resolve()) == (root / "configs", root / "gcs" / "core" / "data" / "models")


def test_packaged_defaults_alone():
    s = settings()
    assert s.vehicle_type_dirs == [CONFIGS / "vehicles"]
    assert sorted(load_vehicle_types()) == ["px4_sih_heavy", "px4_sih_quadx", "quad_a", "quad_b"]
    assert s.find_scenario("paper") == PAPER_SCENARIO
    assert model_path(None, "quad_a", "cnn_lstm_stream") == MODELS / "quad_a_cnn_lstm_stream.pt"


def test_a_users_vehicle_type_is_added_and_shadows_a_packaged_one_by_name(monkeypatch, tmp_path):
    mine = tmp_path / "types"
    _own_type(mine)
    packaged_mass = load_vehicle_types()["quad_a"].airframe.mass
    _own_type(mine, "quad_a", mass=packaged_mass + 0.25)
    monkeypatch.setenv("FORMATION_GCS_VEHICLE_TYPES", str(mine))
    types = load_vehicle_types()
    # the packaged ones were not copied
    assert sorted(types) == ["px4_sih_heavy", "px4_sih_quadx", "quad_a", "quad_b", "quad_c"]
    assert types["quad_a"].airframe.mass == packaged_mass + 0.25  # exact: the value written, read back


def test_folders_from_the_environment_are_a_path_list(monkeypatch, tmp_path):
    first, second = tmp_path / "a", tmp_path / "b"
    for folder in (first, second):
        folder.mkdir()
    shutil.copy(PAPER_SCENARIO, second / "paper.yaml")
    (second / "model.pt").write_bytes(b"")
    shutil.copy(PAPER_SCENARIO, first / "mine.yaml")
    monkeypatch.setenv("FORMATION_GCS_SCENARIOS", os.pathsep.join(map(str, (first, second))))
    monkeypatch.setenv("FORMATION_GCS_MODELS", str(second))
    s = settings()
    assert s.scenario_dirs == [first, second, CONFIGS / "scenarios"]
    assert s.find_scenario("paper") == second / "paper.yaml"  # the user's copy before the packaged one
    assert s.find_scenario("mine") == first / "mine.yaml"
    assert s.find_model("model.pt") == second / "model.pt"
    assert s.model_output == second


def test_file_then_environment_then_command_line(monkeypatch, tmp_path):
    from_file, from_env, from_cli = (tmp_path / n for n in ("file", "env", "cli"))
    for folder in (from_file, from_env, from_cli):
        folder.mkdir()
    config = tmp_path / "settings.yaml"
    config.write_text(yaml.safe_dump({"models": [str(from_file)], "scenarios": [str(from_file)]}))
    monkeypatch.setenv("FORMATION_GCS_SETTINGS", str(config))
    assert settings().models == [from_file]
    monkeypatch.setenv("FORMATION_GCS_MODELS", str(from_env))
    assert settings().models == [from_env] and settings().scenarios == [from_file]
    configure(models=[from_cli])
    assert os.environ["FORMATION_GCS_MODELS"] == str(from_cli)  # child processes inherit the CLI's folders
    assert settings().models == [from_cli] and settings().scenarios == [from_file]


def test_the_default_settings_file_is_in_the_users_config_folder(monkeypatch, tmp_path):
    folder = tmp_path / "types"
    _own_type(folder)
    config = tmp_path / "no-config" / "formation-gcs" / "settings.yaml"
    config.parent.mkdir(parents=True)
    config.write_text(yaml.safe_dump({"vehicle_types": [str(folder)]}))
    assert "quad_c" in load_vehicle_types()


def test_bad_settings_name_the_field(monkeypatch, tmp_path):
    monkeypatch.setenv("FORMATION_GCS_MODELS", str(tmp_path / "missing"))
    with pytest.raises(ValueError, match=r"models\.0\s+Path does not point to a directory"):
        settings()
    monkeypatch.delenv("FORMATION_GCS_MODELS")
    config = tmp_path / "settings.yaml"
    config.write_text("modles: [.]\n")
    monkeypatch.setenv("FORMATION_GCS_SETTINGS", str(config))
    with pytest.raises(ValueError, match=r"modles\s+Extra inputs are not permitted"):
        Settings()


def test_an_unknown_scenario_names_where_it_was_looked_for():
    with pytest.raises(FileNotFoundError, match=f"scenario 'nowhere'.*{CONFIGS / 'scenarios'}"):
        settings().find_scenario("nowhere")


def test_cli_folder_that_does_not_exist_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--models", str(tmp_path / "missing"), "vehicle-types"])
    assert exit_.value.code == 2
    assert "settings: models.0: Path does not point to a directory" in capsys.readouterr().err


def test_a_named_settings_file_must_exist(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--settings", str(tmp_path / "missing.yaml"), "vehicle-types"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert f"settings file {tmp_path / 'missing.yaml'} (FORMATION_GCS_SETTINGS) does not exist" in err


def test_cli_vehicle_types_lists_the_users_type(tmp_path, capsys):
    _own_type(tmp_path / "types")
    assert cli.main(["--vehicle-types", str(tmp_path / "types"), "vehicle-types"]) == 0
    names = [line.split()[0] for line in capsys.readouterr().out.splitlines()[1:]]
    assert names == ["quad_c", "px4_sih_heavy", "px4_sih_quadx", "quad_a", "quad_b"]  # the user's folder first


@pytest.mark.parametrize(("value", "message"), [
    ("1e6", "planner.time_limit: Input should be less than or equal to 3600"),
    ("0", "planner.time_limit: Input should be greater than 0"),
    ("nan", "planner.time_limit: Input should be a finite number"),
])
def test_plan_overrides_are_validated_as_a_file_is(value, message, capsys):
    """Refused before any flight, with the field and its limit named."""
    assert cli.main(["plan", "paper", "--time-limit", value]) == 2
    assert f"{PAPER_SCENARIO} with the command line's options: {message}" in capsys.readouterr().err
