"""Access control of the memory's HTTP API: a bearer token guards POST /reset (and, optionally, reads),
checked on a real uvicorn server with httpx."""

from __future__ import annotations

import secrets
from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from occ4m.memory.api import create_app
from occ4m.memory.auth import TOKEN_ENV, TOKEN_FILE_ENV, TokenAuth
from occ4m.memory.service import HttpServer
from occ4m.memory.store import MemoryStore
from occ4m.memory.synthetic import scene

TOKEN = secrets.token_urlsafe(24)


@pytest.fixture
def store() -> MemoryStore:
    store = MemoryStore()
    for frame in scene(np.random.default_rng(3), 20):
        store.ingest_frame(frame)
    return store


def serve(store: MemoryStore, auth: TokenAuth) -> Iterator[httpx.Client]:
    with (
        HttpServer(create_app(store, auth=auth), "127.0.0.1", 0) as server,
        httpx.Client(base_url=server.url, timeout=10) as client,
    ):
        yield client


@pytest.fixture
def guarded(store: MemoryStore) -> Iterator[httpx.Client]:
    yield from serve(store, TokenAuth(TOKEN))


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_reset_without_a_token_is_refused_and_changes_nothing(store: MemoryStore, guarded: httpx.Client):
    before = store.snapshot_json()
    for headers in ({}, bearer("x" * 32), {"Authorization": f"Basic {TOKEN}"}, {"Authorization": TOKEN}):
        response = guarded.post("/reset", headers=headers)
        assert response.status_code == 401, headers
        assert response.headers["www-authenticate"] == "Bearer"
        assert "token" in response.json()["detail"]
    assert store.snapshot_json() == before


def test_reset_with_the_token_starts_a_new_episode_under_the_given_config(
    store: MemoryStore, guarded: httpx.Client
):
    assert len(store.memory) > 0
    response = guarded.post("/reset", headers=bearer(TOKEN), json={"gate_m": 0.2})
    assert response.status_code == 200
    assert response.json() == {"t": None, "frame": None, "objects": []}
    assert store.config.gate_m == 0.2 and len(store.memory) == 0


def test_a_misspelt_config_is_refused_with_its_name(store: MemoryStore, guarded: httpx.Client):
    before = store.snapshot_json()
    response = guarded.post("/reset", headers=bearer(TOKEN), json={"gate_cm": 12})
    assert response.status_code == 422 and "gate_cm" in response.text
    assert store.snapshot_json() == before


def test_reads_are_open_unless_protected(store: MemoryStore, guarded: httpx.Client):
    assert guarded.get("/history").status_code == 200
    for client in serve(store, TokenAuth(TOKEN, protect_reads=True)):
        for path in ("/history", "/healthz", "/events"):
            assert client.get(path).status_code == 401
            assert client.get(path, headers=bearer(TOKEN)).status_code == 200


def test_a_server_without_a_configured_token_refuses_every_mutation(store: MemoryStore):
    for client in serve(store, TokenAuth(None)):
        response = client.post("/reset", headers=bearer(TOKEN))
        assert response.status_code == 401 and TOKEN_ENV in response.json()["detail"]
        assert client.get("/history").status_code == 200


def test_the_token_comes_from_the_environment_and_flags_win():
    assert TokenAuth.from_env(environ={TOKEN_ENV: TOKEN}).token == TOKEN
    assert TokenAuth.from_env(environ={}).token is None
    assert TokenAuth.from_env("y" * 20, environ={TOKEN_ENV: TOKEN}).token == "y" * 20
    assert TokenAuth.from_env(environ={TOKEN_ENV: TOKEN, "OCC4M_API_PROTECT_READS": "1"}).protect_reads
    with pytest.raises(ValueError, match="at least 16"):
        TokenAuth("short")


def test_the_token_can_come_from_a_secrets_file(tmp_path):
    secret = tmp_path / "token"
    secret.write_text(TOKEN + "\n")
    assert TokenAuth.from_env(environ={TOKEN_FILE_ENV: str(secret)}).token == TOKEN
    with pytest.raises(ValueError, match="cannot read the API token file"):
        TokenAuth.from_env(environ={TOKEN_FILE_ENV: str(tmp_path / "missing")})


def test_the_openapi_spec_declares_the_bearer_scheme_on_reset(guarded: httpx.Client):
    spec = guarded.get("/openapi.json").json()
    assert spec["components"]["securitySchemes"]["bearerAuth"]["scheme"] == "bearer"
    assert spec["paths"]["/reset"]["post"]["security"] == [{"bearerAuth": []}]
    assert "security" not in spec["paths"]["/history"]["get"]
