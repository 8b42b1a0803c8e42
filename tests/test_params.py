"""Vehicle types are data: validated at load, with errors naming the file and the field."""

import subprocess
import sys

import numpy as np
import pytest
import yaml

from gcs.core.vehicle_types import VehicleConfigError, load_vehicle_type, load_vehicle_types
from gcs.vehicle.params import pack_parameters
from gcs.vehicle.simulation import Fleet
from tests.conftest import hold


def write_variant(tmp_path, types, edit, name="bad.yaml"):
    doc = types["quad_a"].model_dump()
    edit(doc)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def test_paper_types_hover_at_the_analytic_rotor_speeds(types):
    # the paper's types: about 204 and 557 rad/s; sqrt(m g / 4 b) gives 204.08 and 557.14
    assert types["quad_a"].hover_speed == pytest.approx(204.0, rel=0.01)
    assert types["quad_b"].hover_speed == pytest.approx(557.0, rel=0.01)
    for t in types.values():  # motor constants chosen so that hover sits near mid throttle
        assert 0.45 < t.hover_throttle < 0.55


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda d: d["airframe"].pop("mass"), "airframe.mass", "Field required"),
        (lambda d: d["airframe"].__setitem__("mass", -1.0), "airframe.mass", "greater than 0"),
        (lambda d: d["airframe"].__setitem__("inertia", [0.0075, 0.0, 0.013]), "airframe.inertia.1", "greater than 0"),
        (lambda d: d["attitude"].__setitem__("reaching_gain", float("nan")), "attitude.reaching_gain", "finite"),
        (lambda d: d["position"].__setitem__("max_velocity", "fast"), "position.max_velocity", "number"),
        (lambda d: d["airframe"].__setitem__("masss", 1.0), "airframe.masss", "Extra inputs"),
        (lambda d: d["motor"].__setitem__("speed_range", 50.0), "motor", "hover needs throttle"),
    ],
)
def test_bad_vehicle_file_names_file_and_field(tmp_path, types, edit, field, words):
    path = write_variant(tmp_path, types, edit)
    with pytest.raises(VehicleConfigError) as err:
        load_vehicle_type(path)
    message = str(err.value)
    assert str(path) in message and field in message and words in message


def test_unreadable_and_non_mapping_files_are_reported(tmp_path):
    with pytest.raises(VehicleConfigError, match="cannot read"):
        load_vehicle_type(tmp_path / "missing.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(VehicleConfigError, match="expected a mapping"):
        load_vehicle_type(tmp_path / "list.yaml")


@pytest.mark.subprocess
def test_cli_rejects_bad_file_with_exit_code_2(tmp_path, types):
    path = write_variant(tmp_path, types, lambda d: d["airframe"].__setitem__("mass", 0.0))
    run = subprocess.run([sys.executable, "-m", "gcs", "vehicle-types", str(path)], capture_output=True, text=True)
    assert run.returncode == 2
    assert "airframe.mass" in run.stderr and str(path) in run.stderr


def test_a_third_type_needs_no_code_change(tmp_path, types):
    """A 2 kg type written only as data loads next to the others and hovers in a mixed batch."""
    for name in ("quad_a", "quad_b"):
        (tmp_path / f"{name}.yaml").write_text(yaml.safe_dump(types[name].model_dump()))

    def heavier(d):
        d["name"] = "quad_c"
        d["airframe"]["mass"] = 2.0
        d["airframe"]["inertia"] = [0.03, 0.03, 0.05]
        d["airframe"]["lift_coefficient"] = 2.0e-5  # hover at sqrt(2 * 9.8 / 8e-5) = 495 rad/s
        d["motor"] = {"base_speed": 200.0, "speed_range": 600.0}

    write_variant(tmp_path, types, heavier, "quad_c.yaml")
    known = load_vehicle_types(tmp_path)
    assert sorted(known) == ["quad_a", "quad_b", "quad_c"]
    batch = [known["quad_c"], known["quad_a"]]
    start = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    state = Fleet.hovering_at(start)
    state[:, 9] = 0.3  # a roll-rate kick to recover from
    fleet = Fleet(batch, state)
    fleet.run(hold(start, 10_000))
    assert np.abs(fleet.state[:, :3] - start).max() < 0.01
    assert pack_parameters(batch).shape[0] == 2


def test_duplicate_type_names_are_rejected(tmp_path, types):
    write_variant(tmp_path, types, lambda d: None, "one.yaml")
    write_variant(tmp_path, types, lambda d: None, "two.yaml")
    with pytest.raises(VehicleConfigError, match="already used"):
        load_vehicle_types(tmp_path)
