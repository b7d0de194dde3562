"""Schemathesis over the whole OpenAPI schema against a live server: no input gives a 500.

Each generated request is sent three times: anonymous, with a device token and with an operator
token, so that the handlers behind the auth checks are reached too.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import orjson
import pytest
import schemathesis
from hypothesis import HealthCheck, settings

from app.api.main import create_app
from app.settings import Settings
from app.store import migrate

from .conftest import OPERATOR_TOKEN, LiveServer, make_settings, start_server
from .test_svc_store import grid_roads

# The schema does not depend on the settings; building it needs no server and no database.
schema = schemathesis.openapi.from_dict(
    create_app(Settings(operator_tokens=[OPERATOR_TOKEN], worker="none")).openapi()
)


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LiveServer, str]]:
    tmp: Path = tmp_path_factory.mktemp("fuzz")
    url = f"sqlite:///{tmp / 'fuzz.db'}"
    migrate.upgrade(url)
    srv = start_server(make_settings(url, tmp, max_bbox_deg2=0.5))
    with srv.operator as op:
        op.post(
            "/v1/admin/roads",
            content=orjson.dumps(grid_roads(3)),
            headers={"Content-Type": "application/geo+json"},
        )
    _, token = srv.new_device("fuzzer")
    yield srv, token
    srv.stop()


@schema.parametrize()
@settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_request_gives_a_server_error(
    case: schemathesis.Case, fuzz_server: tuple[LiveServer, str]
) -> None:
    srv, device_token = fuzz_server
    for token in (None, device_token, OPERATOR_TOKEN):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        response = case.call(base_url=srv.url, headers=headers, timeout=60)
        assert response.status_code < 500, (case.method, case.path, response.text)
        assert "Traceback" not in response.text
