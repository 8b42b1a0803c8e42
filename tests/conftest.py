import numpy as np
import pytest

from gcs.formation import load_formation
from gcs.paths import PAPER_SCENARIO
from gcs.vehicle.params import load_vehicle_types


@pytest.fixture(scope="session")
def types():
    return load_vehicle_types()


@pytest.fixture(scope="session")
def mixed(types):
    """Both paper types, alternating, as the paper's formation has them."""
    return [types["quad_a"], types["quad_b"], types["quad_a"], types["quad_b"]]


@pytest.fixture(scope="session")
def paper_formation():
    return load_formation(PAPER_SCENARIO)


def hold(points: np.ndarray, steps: int) -> np.ndarray:
    """(steps, N, 3) references that stay at ``points`` (N, 3)."""
    return np.repeat(np.asarray(points, dtype=np.float64)[None], steps, axis=0)
