"""HTTP fuzzing of the memory's API with schemathesis: requests generated from its own OpenAPI spec, sent
to a real uvicorn server; every answer must conform to the spec, no request may cause a server error, and
the token-guarded routes must refuse requests without the token."""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import positive_data_acceptance

from occ4m.memory.api import create_app
from occ4m.memory.auth import TokenAuth
from occ4m.memory.service import HttpServer
from occ4m.memory.store import MemoryStore
from occ4m.memory.synthetic import scene

TOKEN = secrets.token_urlsafe(24)
FRAMES = [f.model_dump_json() for f in scene(np.random.default_rng(61), 30, push=0.1)]


@pytest.fixture(scope="module")
def store() -> MemoryStore:
    return MemoryStore()


@pytest.fixture(scope="module")
def base_url(store: MemoryStore) -> Iterator[str]:
    with HttpServer(create_app(store, auth=TokenAuth(TOKEN)), "127.0.0.1", 0) as server:
        yield server.url


def fuzz(operation: schemathesis.APIOperation, store: MemoryStore, excluded: list[Any]) -> None:
    @given(case=operation.as_strategy())
    @settings(max_examples=50, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    def conforms(case: schemathesis.Case) -> None:
        if len(store.memory) == 0:  # a reset emptied it: give /objects/{id} something to find
            for line in FRAMES:
                store.ingest(line)
        case.call_and_validate(headers={"Authorization": f"Bearer {TOKEN}"}, excluded_checks=excluded)

    conforms()


def test_every_generated_request_gets_an_answer_that_conforms_to_the_spec(base_url: str, store: MemoryStore):
    schema = schemathesis.openapi.from_url(f"{base_url}/openapi.json")
    operations = [result.ok() for result in schema.get_all_operations()]  # type: ignore[union-attr]
    assert {"/history", "/objects/{track_id}", "/events", "/healthz", "/reset"} <= {
        op.path for op in operations
    }
    for operation in operations:
        # MemoryConfig's cross-field rule (rest_m < motion_onset_m) is beyond JSON Schema: a config the
        # schema allows may still get its 422; and which parameters /query/{name} needs depends on the
        # query named (GET /queries lists them), which one OpenAPI path cannot express. So "valid data is
        # accepted" is not checked for those two; every other check is.
        loose = operation.path in ("/reset", "/query/{name}")
        fuzz(operation, store, [positive_data_acceptance] if loose else [])


def test_the_api_still_answers_after_the_fuzzing(base_url: str):
    health = httpx.get(f"{base_url}/healthz", timeout=10)
    assert health.status_code == 200 and health.json()["status"] == "ok"
