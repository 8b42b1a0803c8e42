"""Planner settings that could only fail at a mission's start are refused at upload, with the field and the choices
(a real uvicorn server and SQLite file, as tests/test_api_requests.py's)."""

from __future__ import annotations

from contextlib import contextmanager

import httpx
import pytest

from tests.test_api_requests import _server, paper_doc
from tests.test_settings import _own_type


@contextmanager
def _api(tmp_path):
    server = _server(tmp_path)
    try:
        with httpx.Client(base_url=server.url, timeout=30) as client:  # s: the first upload may wait for the worker
            yield client
    finally:
        server.stop_thread()


@pytest.fixture
def api(tmp_path):
    with _api(tmp_path) as client:
        yield client


def test_an_unknown_predictor_is_refused_at_upload_naming_the_field_and_the_choices(api):
    doc = paper_doc()
    doc["planner"]["predictor"] = "no_such_predictor"
    r = api.post("/missions", json=doc)
    assert r.status_code == 422, r.text
    [error] = r.json()["detail"]
    assert error["loc"] == "planner.predictor"
    for choice in ("physics", "mass_point", "cnn_lstm_stream", "fc"):
        assert f"'{choice}'" in error["msg"]
    assert api.get("/missions").json()["total"] == 0  # nothing stored


def test_a_trained_predictor_without_a_model_for_a_vehicle_type_is_refused_at_upload(tmp_path, monkeypatch):
    _own_type(tmp_path / "types")  # quad_c: a user's type, no network trained for it
    monkeypatch.setenv("FORMATION_GCS_VEHICLE_TYPES", str(tmp_path / "types"))  # before the server and its worker
    with _api(tmp_path) as api:
        _refused_without_a_model(api)


def _refused_without_a_model(api: httpx.Client) -> None:
    doc = paper_doc()
    doc["formation"]["vehicles"][1]["type"] = "quad_c"
    r = api.post("/missions", json=doc)
    assert r.status_code == 422, r.text
    [error] = r.json()["detail"]
    assert error["loc"] == "planner.predictor"
    assert error["msg"].startswith("no trained cnn_lstm_stream model for vehicle type quad_c "
                                   "(quad_c_cnn_lstm_stream.pt in none of")
    doc["planner"]["predictor"] = "response"  # learned from logs: its own file, and its own way to make one
    [error] = api.post("/missions", json=doc).json()["detail"]
    assert "no trained response model for vehicle types quad_a, quad_b, quad_c (quad_a_response.json" in error["msg"]
    assert "learn one from its logs (gcs learn)" in error["msg"]
    doc["planner"]["predictor"] = "physics"  # needs no model: the same formation is accepted
    assert api.post("/missions", json=doc).status_code == 201
