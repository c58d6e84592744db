"""The memory's HTTP façade (FastAPI): the JSON object history and its parts, read-only.

    GET /history          the current MemorySnapshot (pre-serialised bytes: ~1.7 ms against ~21 ms
                          through jsonable_encoder for 20 KB, DESIGN.md "This machine")
    GET /objects/{id}     one ObjectRecord, 404 for an unknown id
    GET /events?since=N   MemoryEvents with seq >= N, oldest first
    GET /healthz          liveness and the counters of accepted and rejected inputs
    GET /queries          the public memory queries the rules planner uses, as OpenAI-style tool specs
    GET /query/{name}?..  answer one of them on the current history (400 bad parameters, 404 no such
                          query or no answer, 409 ambiguous memory), so an LLM planner with tool calling can use them too;
                          `on=table B` is judged by the caller's `places={"table B": [x, y, z], ...}` (JSON)
    POST /reset           start a new episode, optionally under a new MemoryConfig (needs the API token)
    GET /docs, /openapi.json

Access control (`occ4m.memory.auth`): POST /reset needs `Authorization: Bearer $OCC4M_API_TOKEN` and answers
401 without it; the read endpoints need it too when `OCC4M_API_PROTECT_READS=1`.

`create_app(store)` builds the app around a `MemoryStore`; more routers can be passed in (or added later
with `app.include_router`) — the store is at `app.state.store` and through the `get_store` dependency.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Query, Request
from fastapi.responses import Response

from occ4m.memory.auth import TokenAuth
from occ4m.memory.store import MemoryStore
from occ4m.queries import QUERIES, MemoryQueryError, http_status, run_query, tool_specs
from occ4m.schemas import MemoryConfig, MemoryEvent, MemorySnapshot, ObjectRecord

JSON = "application/json"


async def get_store(request: Request) -> MemoryStore:
    """Dependency: the MemoryStore the app was built around. The cheap read paths are coroutines: a plain
    `def` would cost a thread-pool hop per dependency and endpoint (several ms under load)."""
    store: MemoryStore = request.app.state.store
    return store


Store = Annotated[MemoryStore, Depends(get_store)]

router = APIRouter()


@router.get(
    "/history",
    response_model=MemorySnapshot,
    summary="The JSON object history (MemorySnapshot)",
    responses={200: {"content": {JSON: {}}}},
)
async def history(store: Store) -> Response:
    return Response(content=store.snapshot_json(), media_type=JSON)


@router.get(
    "/objects/{track_id}",
    response_model=ObjectRecord,
    summary="One persistent track",
    responses={404: {"description": "no track has this id"}},
)
async def object_record(track_id: str, store: Store) -> Response:
    body = store.object_json(track_id)
    if body is None:
        raise HTTPException(status_code=404, detail=f"no track with id {track_id!r}")
    return Response(content=body, media_type=JSON)


@router.get("/events", response_model=list[MemoryEvent], summary="Memory events since a sequence number")
def events(
    store: Store,
    since: Annotated[int, Query(ge=0, description="first event sequence number wanted")] = 0,
) -> list[MemoryEvent]:
    return store.events_since(since)


@router.get("/healthz", summary="Liveness and input counters")
async def healthz(store: Store) -> dict[str, Any]:
    return {"status": "ok", **store.stats()}


@router.get("/queries", summary="The public memory queries, as OpenAI-style function tools")
async def query_specs() -> list[dict[str, Any]]:
    return tool_specs()


@router.get(
    "/query/{name}",
    summary="Answer a public memory query on the current history (parameters in the query string)",
    description="Which parameters a query takes is listed by GET /queries; they are plain strings "
    "(`places`, which `on` needs, is a JSON object of named places).",
    responses={
        400: {"description": "missing, unknown or malformed parameters for this query"},
        404: {"description": "no such query, or nothing in memory answers it"},
        409: {"description": "the memory holds several equally good answers"},
    },
)
def query(name: str, request: Request, store: Store) -> dict[str, Any]:
    if name not in QUERIES:
        raise HTTPException(status_code=404, detail=f"no query {name!r}; known: {sorted(QUERIES)}")
    snapshot = MemorySnapshot.model_validate_json(store.snapshot_json())
    try:
        return run_query(snapshot, name, dict(request.query_params))
    except MemoryQueryError as exc:
        raise HTTPException(status_code=http_status(exc), detail=str(exc)) from exc


#: Mutating endpoints; every route here depends on `TokenAuth.write` (see `create_app`).
admin = APIRouter()


@admin.post(
    "/reset",
    response_model=MemorySnapshot,
    summary="Start a new episode: forget every track, optionally under a new MemoryConfig",
    responses={401: {"description": "missing or wrong bearer token"}},
)
def reset(store: Store, config: MemoryConfig | None = None) -> Response:
    store.reset(config)
    return Response(content=store.snapshot_json(), media_type=JSON)


def create_app(
    store: MemoryStore | None = None,
    *,
    routers: Iterable[APIRouter] = (),
    on_startup: Iterable[Callable[[FastAPI], None]] = (),
    title: str = "OCC4M memory",
    auth: TokenAuth | None = None,
) -> FastAPI:
    """The memory's FastAPI app around `store` (a fresh one if None), with `routers` included after the
    memory's own; each `on_startup(app)` runs once the app exists (e.g. to register store hooks).
    `auth` guards the endpoints (default: `TokenAuth.from_env()`, i.e. `OCC4M_API_TOKEN`)."""
    auth = auth if auth is not None else TokenAuth.from_env()
    app = FastAPI(
        title=title,
        version="0.1.0",
        description="The object-centric 4D memory's JSON object history (paper Section 2.2).",
    )
    app.state.store = store if store is not None else MemoryStore()
    app.state.auth = auth
    app.include_router(router, dependencies=[Depends(auth.read)])
    app.include_router(admin, dependencies=[Depends(auth.write)])
    for extra in routers:
        app.include_router(extra)
    for hook in on_startup:
        hook(app)
    return app
