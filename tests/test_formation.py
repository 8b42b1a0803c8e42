"""The formation section of a scenario: validated, errors name the field."""

import pytest
import yaml

from gcs.core.formation import FormationError, load_formation


def _write(tmp_path, vehicles):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({"formation": {"vehicles": vehicles}}))
    return path


def test_paper_formation(paper_formation, types):
    assert [v.type for v in paper_formation.vehicles] == ["quad_a", "quad_b", "quad_a", "quad_b"]
    assert paper_formation.offsets.tolist() == [[-2, 0, 0], [2, 0, 0], [-2, -2, 0], [2, -2, 0]]
    assert [t.name for t in paper_formation.vehicle_types(types)] == ["quad_a", "quad_b", "quad_a", "quad_b"]


@pytest.mark.parametrize(
    ("vehicles", "words"),
    [
        ([{"sysid": 1, "type": "quad_a", "offset": [0, 0, 0]}, {"sysid": 1, "type": "quad_b", "offset": [3, 0, 0]}],
         "vehicles.1.sysid: 1 is already used by vehicles.0"),
        ([{"sysid": 1, "type": "quad_a", "offset": [0, 0, 0]}, {"sysid": 2, "type": "quad_b", "offset": [0.5, 0, 0]}],
         "vehicles.1.offset: 0.50 m from vehicles.0"),
        ([{"sysid": 0, "type": "quad_a", "offset": [0, 0, 0]}], "formation.vehicles.0.sysid"),
        ([{"sysid": 1, "type": "quad_a", "offset": [0, 0]}], "formation.vehicles.0.offset"),
        ([{"sysid": 1, "type": "quad_a", "offset": [0, float("inf"), 0]}], "formation.vehicles.0.offset.1"),
        ([], "formation.vehicles"),
    ],
)
def test_bad_formations_are_rejected_with_the_field(tmp_path, vehicles, words):
    with pytest.raises(FormationError, match=r"s\.yaml") as err:
        load_formation(_write(tmp_path, vehicles))
    assert words in str(err.value)


def test_unknown_vehicle_type_names_the_vehicle(tmp_path, types):
    formation = load_formation(_write(tmp_path, [{"sysid": 7, "type": "quad_z", "offset": [0, 0, 0]}]))
    with pytest.raises(FormationError, match=r"vehicles\.0\.type: unknown vehicle type 'quad_z'"):
        formation.vehicle_types(types)
