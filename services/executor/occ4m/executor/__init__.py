"""OCC4M executor: target binding, cue reprojection, base control and skills (paper Section 2.3).

    from occ4m.executor import Executor

    executor = Executor(env, plan, memory, perception)  # a task env, a Plan, the live memory
    for cue in executor.run():                          # every cue update, as the shell publishes them
        ...
    result = executor.result()                          # the task's native success, per-step figures

The skills are written once against `Robot` (`occ4m.executor.robot`) and `Eyes` (`occ4m.executor.eyes`):
`Executor` is the in-process case (`SimRobot(env)`, `LocalEyes`), `Execution(robot, eyes, plan)` any other,
such as the live robot over Zenoh (`occ4m.executor.remote.RemoteRobot`, `RemoteEyes`; `occ4m serve
executor`).

Importing the package loads numpy, OpenCV and the schemas only: mplib and ManiSkill are imported when an
`ArmPlanner` is built (the `sim` extra), zenoh by the network shell `occ4m.executor.service` (the `service`
extra), LeRobot by `occ4m.executor.pi05.Pi05Runner.load`.
"""

from occ4m.executor.base import BaseTrajectory
from occ4m.executor.binding import CHUNK_S, BindingError, CueBinder, resolve
from occ4m.executor.config import ExecutorConfig
from occ4m.executor.core import Execution, ExecutionResult, Executor, StepResult
from occ4m.executor.eyes import Eyes, LocalEyes, Look
from occ4m.executor.motion import ArmPlanner, MotionPlanningError
from occ4m.executor.protocols import FramePerception, LiveMemory, RobotEnv, TaskEnv
from occ4m.executor.render import draw_ring
from occ4m.executor.robot import FixedBaseRobot, Robot, RobotError, SimRobot
from occ4m.executor.skills import Skill, get_skill, register_skill, skill_names

__all__ = [
    "CHUNK_S",
    "ArmPlanner",
    "BaseTrajectory",
    "BindingError",
    "CueBinder",
    "Execution",
    "ExecutionResult",
    "Executor",
    "ExecutorConfig",
    "Eyes",
    "FixedBaseRobot",
    "FramePerception",
    "LiveMemory",
    "LocalEyes",
    "Look",
    "MotionPlanningError",
    "Robot",
    "RobotEnv",
    "RobotError",
    "SimRobot",
    "Skill",
    "StepResult",
    "TaskEnv",
    "draw_ring",
    "get_skill",
    "register_skill",
    "resolve",
    "skill_names",
]
