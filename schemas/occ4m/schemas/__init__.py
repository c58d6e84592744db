"""The wire contract of OCC4M: every message that crosses a service boundary
(docs/DESIGN.md, "Message contracts").

Models validate and nothing else. Field names are fixed by docs/DESIGN.md; extra fields may be added later, so
incoming messages ignore unknown fields, while configuration files forbid them (a typo must not pass).
"""

from occ4m.schemas.camera import CameraFrame, CameraInfo
from occ4m.schemas.detections import Detection, DetectionFrame
from occ4m.schemas.memory import (
    CoverProbability,
    EventKind,
    MemoryConfig,
    MemoryEvent,
    MemorySnapshot,
    MotionEvent,
    ObjectRecord,
    TrackState,
)
from occ4m.schemas.plan import SKILLS, Cue, Plan, PlanStep, Skill, Target
from occ4m.schemas.robot import (
    EPISODE_PHASES,
    EXECUTOR_STATES,
    EpisodePhase,
    EpisodeStatus,
    ExecutorState,
    ExecutorStatus,
    RobotCommand,
    RobotState,
)

__all__ = [
    "EPISODE_PHASES",
    "EXECUTOR_STATES",
    "SKILLS",
    "CameraFrame",
    "CameraInfo",
    "CoverProbability",
    "Cue",
    "Detection",
    "DetectionFrame",
    "EpisodePhase",
    "EpisodeStatus",
    "EventKind",
    "ExecutorState",
    "ExecutorStatus",
    "MemoryConfig",
    "MemoryEvent",
    "MemorySnapshot",
    "MotionEvent",
    "ObjectRecord",
    "Plan",
    "PlanStep",
    "RobotCommand",
    "RobotState",
    "Skill",
    "Target",
    "TrackState",
]
