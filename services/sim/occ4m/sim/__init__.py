"""OCC4M sim: the task suite T1-T6 as ManiSkill3 environments, a mobile Panda, recording and replay.

    from occ4m.sim import make_env, oracle_frames, record_many
    from occ4m.recording import load_episode

    record_many(["T1"], [0], "out/rec")                 # needs the `maniskill` extra
    episode = load_episode("out/rec/T1_0")
    frames = oracle_frames(episode)                      # perfect detections from simulator state
    env = make_env("T1")                                 # the live env, e.g. to resume from the end state

Importing this package loads no simulator: ManiSkill is imported when an env is built
(``occ4m.sim.envs``, one file per task). ``occ4m.sim.service`` (``occ4m serve sim``) needs the `service`
extra; ``occ4m.sim.layout`` holds the suite's fixed geometry.
"""

from occ4m.sim.oracle import (
    TargetPoint,
    TransferTarget,
    camera_info,
    ground_truth_points,
    oracle_frames,
    visible_mask,
)
from occ4m.sim.record import (
    make_env,
    parse_seeds,
    parse_tasks,
    record_episode,
    record_many,
    restore_end_state,
    source_hash,
)
from occ4m.sim.tasks import ENV_IDS, TASKS

__all__ = [
    "ENV_IDS",
    "TASKS",
    "TargetPoint",
    "TransferTarget",
    "camera_info",
    "ground_truth_points",
    "make_env",
    "oracle_frames",
    "parse_seeds",
    "parse_tasks",
    "record_episode",
    "record_many",
    "restore_end_state",
    "source_hash",
    "visible_mask",
]
