"""An executor restarted mid-plan resumes the plan it was following (`--state-dir`,
`occ4m.executor.planstate`), over real Zenoh sessions on loopback against a stand-in lockstep robot that
also plays the memory (`memory/history`), the planner (`planner/plan`, counted) and `sim/evaluate`: the
executor runs as a real `occ4m serve executor` process, is killed (SIGKILL) during step 1 of a 3-step plan
and started again; a state file that is corrupt, another robot's or another episode's is set aside and
counted, and the episode is planned afresh. No simulator: the live robot's own test is
test_executor_live.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from occ4m import transport
from occ4m.executor.planstate import STATE_FILE, PlanState, PlanStore
from occ4m.schemas import ExecutorStatus, Plan, RobotCommand, RobotState

ROBOT = "robot-resume"
EPISODE = {"task": "T1", "seed": 3, "episode_id": "ep-live-1"}
ARM0 = [0.0, 0.1, 0.0, -2.2, 0.0, 2.3, 0.785]
REST = [0.0, 0.0, 0.0, 0.0, -0.4, 0.0, -2.0, 0.0, 1.8, 0.785, 0.04, 0.04]
CAMERA = {"name": "shoulder", "width": 4, "height": 4, "K": [[2.0, 0, 2.0], [0, 2.0, 2.0], [0, 0, 1]],
          "world_to_camera": [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 1.0]]}  # fmt: skip
#: three cheap steps (joint-space paths, no motion planner): each a different pose, so each commands
PLAN = Plan.model_validate({"steps": [{"skill": "reset"}, {"skill": "reset"}, {"skill": "reset"}]})


class StandIn:
    """A lockstep robot (one RobotState per command answering the newest state, `last_command_seq` as the
    live robot's), its EpisodeStatus (acting, `episode_id`) once a second, and the services the executor
    asks: memory/history, planner/plan (answers PLAN, counts the queries), sim/evaluate."""

    def __init__(self, session: zenoh.Session, keys: transport.Keys) -> None:
        self.session, self.keys = session, keys
        self.seq, self.t, self.arm, self.last_cmd, self.frame = 0, 2.0, list(ARM0), None, 19
        self.commands: list[RobotCommand] = []
        self.plan_queries = 0
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.state_pub = transport.reliable_publisher(session, keys.robot_state)
        self.episode_pub = transport.reliable_publisher(session, keys.episode)
        self.frame_pub = transport.reliable_publisher(session, keys.camera_frame("shoulder"))
        self.snapshot_pub = transport.reliable_publisher(session, keys.snapshot)
        self.subs = [session.declare_subscriber(keys.robot_command, self._on_command)]
        self.queryables = [
            session.declare_queryable(keys.history, self._answer(self.snapshot)),
            session.declare_queryable(keys.plan, self._answer(self._plan)),
            session.declare_queryable(keys.evaluate, self._answer(lambda: {"success": True})),
        ]
        self.thread = threading.Thread(target=self._beat, daemon=True)
        self.thread.start()

    def _answer(self, body: Any) -> Any:
        return lambda q: q.reply(q.key_expr, json.dumps(body()))

    def _plan(self) -> dict[str, Any]:
        with self.lock:
            self.plan_queries += 1
        return PLAN.model_dump(mode="json", exclude_none=True)

    def snapshot(self) -> dict[str, Any]:
        return {"t": self.t, "frame": self.frame, "objects": []}

    def episode(self) -> dict[str, Any]:
        return {**EPISODE, "goal": "tidy up", "phase": "acting", "t": self.t, "lockstep": True, "frame": 19,
                "rest_qpos": REST, "collision_boxes": []}  # fmt: skip

    def state(self) -> RobotState:
        return RobotState(
            seq=self.seq, t=self.t, arm=self.arm, fingers=[0.04, 0.04], gripper=1.0, base=[0.0, 0.0, 0.0],
            mount_pose=[0.0, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0], control_dt=0.05, frame=self.frame,
            last_command_seq=self.last_cmd,
        )  # fmt: skip

    def _beat(self) -> None:
        while not self.stop.wait(0.3):
            self.episode_pub.put(json.dumps(self.episode()))
            with self.lock:  # the same state again, for an executor that joins late (as the live robot)
                self.state_pub.put(self.state().model_dump_json())

    def _on_command(self, sample: zenoh.Sample) -> None:
        cmd = RobotCommand.model_validate_json(sample.payload.to_bytes())
        with self.lock:
            self.commands.append(cmd)
            fresh = self.last_cmd is None or cmd.seq > self.last_cmd
            if fresh and cmd.state_seq == self.seq:  # the live robot's gate: no replay, this very state
                self.arm, self.last_cmd = list(cmd.arm), cmd.seq
                self.seq, self.t = self.seq + 1, round(self.t + 0.05, 6)
                if self.seq % 2 == 0:  # the camera at half the control rate, the memory folding each frame
                    self.frame += 1
                    image = np.zeros((4, 4, 3), np.uint8)
                    payload, header = transport.encode_frame(image, CAMERA, self.t, self.frame)
                    self.frame_pub.put(payload, attachment=header)
                    self.snapshot_pub.put(json.dumps(self.snapshot()))
                self.state_pub.put(self.state().model_dump_json())

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        for x in [
            *self.subs,
            *self.queryables,
            self.state_pub,
            self.episode_pub,
            self.frame_pub,
            self.snapshot_pub,
        ]:
            x.undeclare()


class Statuses:
    def __init__(self, session: zenoh.Session, keys: transport.Keys) -> None:
        self.items: list[dict[str, Any]] = []
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(keys.executor_status, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        data = json.loads(sample.payload.to_bytes())
        ExecutorStatus.model_validate(data)
        with self.cond:
            self.items.append(data)
            self.cond.notify_all()

    def wait(self, predicate: Any, timeout: float = 120) -> dict[str, Any]:
        with self.cond:
            assert self.cond.wait_for(lambda: any(predicate(s) for s in self.items), timeout), self.items[-3:]
            return next(s for s in self.items if predicate(s))


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Any]:
    port = transport.free_port()
    router = transport.TransportConfig.loopback(port, mode="router", robot=ROBOT).open()
    cfg = transport.TransportConfig.loopback(port, robot=ROBOT)
    session = cfg.open()
    keys = cfg.keys()
    robot, statuses = StandIn(session, keys), Statuses(session, keys)
    procs: list[subprocess.Popen[bytes]] = []

    def executor() -> subprocess.Popen[bytes]:
        log = (tmp_path / f"executor-{len(procs)}.log").open("wb")
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "occ4m", "serve", "executor", "--state-dir", str(tmp_path / "state"),
             "--lockstep", "--watch", "", "--episodes", "1", "--hold-timeout", "20", "--connect", f"tcp/127.0.0.1:{port}",
             "--mode", "client", "--no-multicast", "--robot", ROBOT],
            stdout=log, stderr=subprocess.STDOUT))  # fmt: skip
        return procs[-1]

    def logs() -> str:
        return "\n".join(p.read_text()[-2500:] for p in sorted(tmp_path.glob("executor-*.log")))

    try:
        yield robot, statuses, executor, PlanStore(tmp_path / "state", ROBOT), logs
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
        robot.close()
        statuses.sub.undeclare()
        session.close()
        router.close()


def done(status: dict[str, Any]) -> bool:
    return status["state"] in ("done", "failed")


@pytest.mark.slow
def test_an_executor_killed_mid_plan_resumes_that_plan_at_its_step(rig):
    robot, statuses, executor, store, logs = rig
    first = executor()
    running = statuses.wait(lambda s: s.get("step") == 1 and s["state"] == "running")
    saved = store.load()  # written before the step's status went out
    assert saved is not None and (saved.plan_id, saved.step) == (running["plan_id"], 1), logs()
    assert saved.plan == PLAN and saved.episode_id == EPISODE["episode_id"]
    first.send_signal(signal.SIGKILL)  # a crash: nothing runs on the way out
    first.wait(timeout=10)
    with robot.lock:
        before = len(robot.commands)
    assert before > 0
    second = executor()
    end = statuses.wait(done)  # the first executor, killed, never ended the episode
    assert second.wait(timeout=30) == 0, logs()
    assert end["state"] == "done", (end.get("reason"), logs())
    assert (
        end["resumed"] == {"plan_id": running["plan_id"], "step": 1} and end["plan_id"] == running["plan_id"]
    )
    assert [s["outcome"] for s in end["steps"]] == ["before restart", "ok", "ok"]
    assert robot.plan_queries == 1, "the restarted executor asked the planner again"
    with robot.lock:  # the restarted executor's commands go on above the robot's last seq: none refused
        resumed = robot.commands[before:]
        assert resumed and all(c.seq > robot.commands[before - 1].seq for c in resumed)
        assert robot.last_cmd == robot.commands[-1].seq
    assert not store.path.exists(), "the episode is over: its plan must not be resumed again"


def foreign(store: PlanStore) -> None:
    store.save(PlanState(robot=ROBOT, **EPISODE, plan_id="p-other", plan=PLAN, step=2))
    text = store.path.read_text().replace(ROBOT, "another-robot")
    store.path.write_text(text)


def stale(store: PlanStore) -> None:
    store.save(
        PlanState(robot=ROBOT, **{**EPISODE, "episode_id": "ep-before"}, plan_id="p-old", plan=PLAN, step=2)
    )


def corrupt(store: PlanStore) -> None:
    store.directory.mkdir(parents=True)
    store.path.write_bytes(b'{"version": 1, "robot": "robot-resume", "step": \xff')


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "write"), [("corrupt", corrupt), ("foreign", foreign), ("stale", stale)])
def test_a_state_file_not_of_this_episode_is_set_aside_counted_and_the_episode_planned_afresh(
    rig, kind, write
):
    robot, statuses, executor, store, logs = rig
    write(store)
    proc = executor()
    end = statuses.wait(done)
    assert proc.wait(timeout=30) == 0, logs()
    assert end["state"] == "done" and end["resumed"] is None, (end.get("reason"), logs())
    assert end["plan_state_errors"] == {kind: 1}
    assert [s["outcome"] for s in end["steps"]] == ["ok", "ok", "ok"] and robot.plan_queries == 1
    assert (store.path.parent / f"{STATE_FILE}.rejected").exists() and not store.path.exists()


def test_the_state_file_is_replaced_whole_and_read_back(tmp_path: Path):
    store = PlanStore(tmp_path / "s", ROBOT)
    assert store.load() is None
    for step in range(3):
        store.save(PlanState(robot=ROBOT, **EPISODE, plan_id="p1", plan=PLAN, step=step))
    assert store.load() == PlanState(robot=ROBOT, **EPISODE, plan_id="p1", plan=PLAN, step=2)
    assert os.listdir(store.directory) == [STATE_FILE]  # no temporary file left beside it
    assert store.load().matches({**EPISODE, "phase": "acting"}) is None
    assert "announces no episode_id" in str(store.load().matches({"task": "T1", "seed": 3}))
    with pytest.raises(ValueError, match="beyond the plan"):
        PlanState(robot=ROBOT, **EPISODE, plan_id="p1", plan=PLAN, step=3)
