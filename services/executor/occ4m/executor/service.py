"""`occ4m serve executor`: the executor's network shell: it keeps the current plan step's cue grounded in
the live memory and publishes every cue update.

    subscribes   occ4m/<robot>/memory/snapshot         the live memory (validated; the newest is kept)
                 occ4m/<robot>/camera/<camera>/frame   only the CameraFrame header: time and calibration
    queries      occ4m/<robot>/planner/plan            once, with `--goal`, at `--plan-at-frame` (or first track)
    publishes    occ4m/<robot>/executor/cue            one Cue per camera frame while a step is active,
                                                       congestion control BLOCK (no cue is ever dropped)
    liveliness   occ4m/<robot>/@alive/executor

API for the skills (`occ4m.executor.core`): `ExecutorService.follow(plan)` starts at step 0;
`advance()` moves to the next step (returns False after the last); `publish(cue)` sends a cue computed
elsewhere (e.g. each cue of `Executor.run()`); `on_cue` hooks see every cue published. The shell never
calls the planner twice for one plan (paper Section 2.3).
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import zenoh
from pydantic import ValidationError

from occ4m import transport
from occ4m.executor.binding import CHUNK_S, BindingError, CueBinder
from occ4m.geometry import Calibration
from occ4m.schemas import Cue, MemorySnapshot, Plan

log = logging.getLogger("occ4m.executor.service")
JSON = zenoh.Encoding.APPLICATION_JSON


class ExecutorService:
    """Cue publisher: binds the active plan step against the live memory at every camera frame."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: transport.Keys,
        camera: str = "shoulder",
        chunk_s: float = CHUNK_S,
    ) -> None:
        self.session, self.keys, self.camera, self.chunk_s = session, keys, camera, chunk_s
        self.snapshot: MemorySnapshot | None = None
        self.plan: Plan | None = None
        self.step_index = -1
        self.published = 0
        self.counts: Counter[str] = Counter()
        self.on_cue: list[Callable[[Cue], None]] = []
        self.on_snapshot: list[Callable[[MemorySnapshot], None]] = []
        self._binder: CueBinder | None = None
        self._seq = 0
        self._lock = threading.Lock()
        self._publisher = transport.reliable_publisher(session, keys.cue)
        self._snapshots = session.declare_subscriber(keys.snapshot, self._on_snapshot)
        self._frames = session.declare_subscriber(keys.camera_frame(camera), self._on_frame)
        self._token: zenoh.LivelinessToken | None = None

    def declare_alive(self) -> None:
        self._token = transport.declare_alive(self.session, self.keys, "executor")

    # -- plan --------------------------------------------------------------------------------------------

    def follow(self, plan: Plan) -> None:
        """Start executing `plan` at its first step."""
        with self._lock:
            self.plan, self.step_index = plan, -1
        self.advance()

    def advance(self) -> bool:
        """Move to the next step with a target (reset has no cue); False once the plan is done."""
        with self._lock:
            if self.plan is None:
                return False
            self.step_index += 1
            while self.step_index < len(self.plan.steps) and self.plan.steps[self.step_index].target is None:
                self.step_index += 1
            if self.step_index >= len(self.plan.steps):
                self._binder = None
                return False
            step = self.plan.steps[self.step_index]
            self._binder = CueBinder(self.step_index, step, chunk_s=self.chunk_s, seq=self._seq)
            return True

    # -- Zenoh -------------------------------------------------------------------------------------------

    def _on_snapshot(self, sample: zenoh.Sample) -> None:
        try:
            snapshot = MemorySnapshot.model_validate_json(sample.payload.to_bytes())
        except ValidationError as exc:
            self.counts["invalid_snapshot"] += 1
            log.warning("invalid MemorySnapshot: %s", exc.errors()[:1])
            return
        self.snapshot = snapshot
        for hook in list(self.on_snapshot):
            hook(snapshot)

    def _on_frame(self, sample: zenoh.Sample) -> None:
        try:
            header = transport.decode_header(
                sample.attachment.to_bytes() if sample.attachment is not None else None
            )
        except transport.FrameError as exc:
            self.counts["invalid_frame"] += 1
            log.warning("%s", exc)
            return
        with self._lock:
            binder, snapshot = self._binder, self.snapshot
            if binder is None or snapshot is None:
                return
            try:
                cue = binder.cue(
                    header.t,
                    header.frame,
                    snapshot,
                    Calibration.from_camera(header.camera),
                    header.camera.name,
                )
            except BindingError as exc:
                self.counts["unbound"] += 1
                log.warning("%s", exc)
                return
            self._seq = binder.seq
        self.publish(cue)

    def publish(self, cue: Cue) -> None:
        self._publisher.put(cue.model_dump_json(), encoding=JSON)
        self.published += 1
        for hook in list(self.on_cue):
            hook(cue)

    def publish_all(self, cues: Iterable[Cue]) -> int:
        """Publish every cue of an executor run (`Executor.run()`), in order; returns how many."""
        n = 0
        for cue in cues:
            self.publish(cue)
            n += 1
        return n

    def request_plan(self, goal: str, timeout: float = 60.0) -> Plan:
        """Ask `planner/plan` once for `goal` (the planner reads the memory itself)."""
        payload = json.dumps({"goal": goal})
        for reply in self.session.get(self.keys.plan, payload=payload, timeout=timeout):
            if reply.ok is not None:
                return Plan.model_validate_json(reply.ok.payload.to_bytes())
            reason = reply.err.payload.to_string() if reply.err is not None else "no reason"
            raise RuntimeError(f"planner refused: {reason}")
        raise RuntimeError(f"no planner answered {self.keys.plan} within {timeout:g} s")

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
        self._frames.undeclare()
        self._snapshots.undeclare()
        self._publisher.undeclare()


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="occ4m serve executor", description=__doc__.split("\n\n")[0])
    parser.add_argument("--plan", type=Path, help="a Plan JSON to follow from the start")
    parser.add_argument("--goal", default="", help="ask the planner for this goal once, see --plan-at-frame")
    parser.add_argument(
        "--plan-at-frame",
        type=int,
        default=-1,
        help="plan when the memory has folded in this frame (default -1: as soon as it holds a track)",
    )
    parser.add_argument("--camera", default="shoulder", help="camera whose view the cue is reprojected into")
    parser.add_argument("--chunk", type=float, default=CHUNK_S, help="re-grounding period, s (paper: 0.8)")
    transport.add_arguments(parser)
    return parser.parse_args(list(argv))


def main(argv: Sequence[str]) -> int:
    args = parse_args(argv)
    transport.configure_logging()
    plan = None
    if args.plan is not None:
        try:
            plan = Plan.model_validate_json(args.plan.read_bytes())
        except (OSError, ValidationError) as exc:
            log.error("cannot use plan %s: %s", args.plan, exc)
            return 2
    joined = transport.join(args, log)
    if joined is None:
        return 1
    cfg, session = joined
    service = ExecutorService(session, cfg.keys(), args.camera, args.chunk)
    if plan is not None:
        service.follow(plan)
    elif args.goal.strip():
        asked = threading.Event()

        def plan_once(snapshot: MemorySnapshot) -> None:
            ready = (
                snapshot.objects if args.plan_at_frame < 0 else (snapshot.frame or 0) >= args.plan_at_frame
            )
            if ready and not asked.is_set():
                asked.set()
                threading.Thread(target=ask, daemon=True).start()

        def ask() -> None:
            try:
                service.follow(service.request_plan(args.goal))
                log.info("following a %d-step plan", len(service.plan.steps) if service.plan else 0)
            except (RuntimeError, ValidationError) as exc:
                log.error("planning failed: %s", exc)

        service.on_snapshot.append(plan_once)
    service.declare_alive()
    try:
        transport.wait_for_signal()
    finally:
        service.close()
        session.close()
    log.info("executor stopped after %d cues", service.published)
    return 0
