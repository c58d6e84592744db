"""Memory viewer: push latency and replay cost (issue 10).

`push`: from `MemoryStore.ingest` of a frame to the `snapshot` Server-Sent Event arriving at a connected
client (httpx, real uvicorn on loopback), with N tracks in the scene. `replay open`: folding a whole
stream through a fresh Memory and keeping every frame's snapshot; `replay frame`: one
GET /viewer/replay/frame (what a slider move costs). Medians over the frames.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from memory_update import CAMERA, CLASSES  # the same scene as the memory update benchmark

from occ4m.memory.api import create_app
from occ4m.memory.service import HttpServer
from occ4m.memory.store import MemoryStore
from occ4m.memory.viewer import viewer_hook
from occ4m.memory.viewer_replay import ReplayLibrary
from occ4m.schemas import DetectionFrame


def frames(n: int, count: int, seed: int = 0) -> list[bytes]:
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(0.25 * (i % side), 0.25 * (i // side), 0.02) for i in range(n)])
    out = []
    for k in range(count):
        pts = grid + rng.normal(0, 0.002, (n, 3)) * [1, 1, 0]
        pts[: max(1, n // 10), 0] += 0.01 * k  # a tenth of the objects slide 1 cm per frame
        dets = [{"label": CLASSES[i % 5], "position": pts[i].tolist()} for i in range(n)]
        out.append(
            DetectionFrame(t=0.1 * k, frame=k, camera=CAMERA, detections=dets).model_dump_json().encode()
        )
    return out


def push_latency(n: int, count: int) -> float:
    store = MemoryStore()
    root = Path(".")
    app = create_app(store, on_startup=[viewer_hook(ReplayLibrary([root]))])
    server = HttpServer(app, "127.0.0.1", 0)
    server.start()
    lat: list[float] = []
    got = threading.Event()
    sent: list[float] = [0.0]
    try:
        with (
            httpx.Client(base_url=f"http://127.0.0.1:{server.port}", timeout=30) as http,
            http.stream("GET", "/viewer/stream") as response,
        ):
            lines = response.iter_lines()
            next(line for line in lines if line.startswith("data: "))  # the initial state

            def reader() -> None:
                kind = ""
                for line in lines:
                    if line.startswith("event: "):
                        kind = line[7:]
                    elif line.startswith("data: ") and kind == "snapshot":
                        lat.append(time.perf_counter() - sent[0])
                        got.set()
                        if len(lat) == count:
                            return

            thread = threading.Thread(target=reader, daemon=True)
            thread.start()
            for payload in frames(n, count):
                got.clear()
                sent[0] = time.perf_counter()
                store.ingest(payload)
                if not got.wait(10):
                    raise RuntimeError("no snapshot event within 10 s")
    finally:
        server.stop()
    return statistics.median(lat) * 1e3


def replay_costs(n: int, count: int, tmp: Path) -> tuple[float, float]:
    stream = tmp / f"bench_{n}.jsonl"
    stream.write_bytes(b"\n".join(frames(n, count)) + b"\n")
    library = ReplayLibrary([stream])
    t0 = time.perf_counter()
    library.get(stream.name)
    opened = time.perf_counter() - t0
    app = create_app(MemoryStore(), on_startup=[viewer_hook(library)])
    server = HttpServer(app, "127.0.0.1", 0)
    server.start()
    times = []
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{server.port}", timeout=30) as http:
            for i in range(0, count, max(1, count // 50)):
                t0 = time.perf_counter()
                http.get("/viewer/replay/frame", params={"name": stream.name, "index": i}).raise_for_status()
                times.append(time.perf_counter() - t0)
    finally:
        server.stop()
    return opened * 1e3, statistics.median(times) * 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=200)
    args = parser.parse_args()
    print(
        "| tracks | push: ingest → SSE snapshot (ms) | replay open, whole stream (ms) | replay frame GET (ms) |"
    )
    print("|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in (10, 100):
            push = push_latency(n, args.frames)
            opened, frame = replay_costs(n, args.frames, Path(tmp))
            print(f"| {n} | {push:.2f} | {opened:.0f} ({args.frames} frames) | {frame:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
