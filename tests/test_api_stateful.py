"""A mission's whole life over the API under every schemathesis check: upload, start, abort while it flies, then its
recorded files and its replay, against a real `gcs serve` flying a real `sim-bridge run` fleet over UDP.

tests/test_api_schemathesis.py fuzzes every operation with generated data; generated scenario documents are almost
never flyable, so its stateful phase never gets a mission into the air. This run follows the links itself with a
flyable document, and schemathesis judges every answer (status codes, content types, headers and bodies against the
published schema, server errors, and the checks that send requests of their own).
"""

from __future__ import annotations

import time

import pytest
import schemathesis
import schemathesis.specs.openapi.checks  # registers the OpenAPI checks
import yaml
from schemathesis.checks import CHECKS

from gcs.core.settings import PAPER_SCENARIO
from tests.test_api_requests import TOKEN
from tests.test_mission_e2e import rig  # noqa: F401  (the fixture: sim-bridge fleet + gcs serve)

pytestmark = [pytest.mark.realtime, pytest.mark.subprocess, pytest.mark.slow]
ALL = CHECKS.get_all()
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def test_upload_start_abort_and_the_recording_pass_every_check(rig):  # noqa: F811
    r = rig(token=TOKEN)  # the schema says every operation needs the bearer token: ignored_auth checks it does
    r.fleet_ready()
    base = f"http://127.0.0.1:{r.api_port}"
    schema = schemathesis.openapi.from_url(f"{base}/api/v1/openapi.json")
    answers = []

    def call(method: str, path: str, **case):
        operation = schema[f"/api/v1{path}"][method]
        c = operation.Case(**case)
        response = c.call(base_url=base, headers=AUTH)
        c.validate_response(response, checks=ALL, headers=AUTH)  # raises, naming the check, on any failure
        answers.append((method, path, response.status_code))
        return response

    document = yaml.safe_load(PAPER_SCENARIO.read_text())
    mission = call("POST", "/missions", body=document, media_type="application/json").json()["id"]
    ids = {"mission_id": mission}
    assert call("GET", "/missions/{mission_id}", path_parameters=ids).json()["state"] == "queued"
    assert call("POST", "/missions/{mission_id}/start", path_parameters=ids).status_code == 202
    r.until(lambda: r.http.get(f"/missions/{mission}").json()["state"] == "flying", 60, "the mission did not fly")
    time.sleep(2.0)  # under way
    assert call("POST", "/missions/{mission_id}/abort", path_parameters=ids).status_code in (200, 202)
    ended = r.until(lambda: (m := r.http.get(f"/missions/{mission}").json())["state"] == "aborted"
                    and m["recording"] and m, 30, "the abort did not end the mission")
    assert ended["result"] is not None
    assert call("POST", "/missions/{mission_id}/start", path_parameters=ids).status_code == 409  # once only
    for name in ("flight.tlog", "result.json", "mission.log"):
        body = call("GET", "/missions/{mission_id}/files/{name}", path_parameters=ids | {"name": name}).content
        assert len(body) > 100, name
    timeline = call("GET", "/missions/{mission_id}/replay", path_parameters=ids).json()
    assert len(timeline["t"]) > 20  # at least 2 s of flight at 10 samples a second
    listed = call("GET", "/missions", query={"limit": 5}).json()
    assert listed["total"] == 1 and listed["missions"][0]["id"] == mission
    assert all(code < 500 for _, _, code in answers), answers
