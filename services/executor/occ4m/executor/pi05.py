"""The π0.5 adapter: observation and action mapping between the OCC4M executor and LeRobot's `PI05Policy`
(paper Section 2.3: the low-level policy gets only the current shoulder and wrist images with the rendered
cue, the joint state and one skill word).

The batch has exactly the features `occ4m demos` writes (`occ4m.eval.demos`, docs/lerobot.md), so a
checkpoint fine-tuned on that dataset is served with the same names and vectors it was trained on; the
checkpoint's own preprocessor (lerobot's `PolicyProcessorPipeline`, saved beside the weights by
`lerobot-train`) renames the cameras to the policy's (`--rename_map`), normalizes, tokenizes and pads, and
its postprocessor unnormalizes the actions. The mapping is numpy + OpenCV only, importable on any host;
`Pi05Runner` imports lerobot and torch only when it is built.

Batch (LeRobot conventions, one sample):

| key | value |
|---|---|
| `observation.images.shoulder` | shoulder image with the cue ring, float32 [1, 3, H, W] in [0, 1] (the policy resizes with padding to 224) |
| `observation.images.wrist` | wrist image, float32 [1, 3, H, W] in [0, 1] |
| `observation.state` | float32 [1, 12]: base x, y, yaw; 7 arm joints (rad); 2 finger joints (m) |
| `task` | `[skill word]`, e.g. `["pick"]` |

Action: a chunk [T, 11] (the dataset's `action`): base x, y, yaw targets, 7 absolute arm joint targets (rad)
and a gripper command in [-1, 1] (+1 open, -1 closed, as ManiSkill's `pd_joint_pos` Panda), one row per
control step, the rows `LiveLoop.run_actions` executes; the first `CHUNK_S` (0.8 s) of a chunk runs, then the
cue is re-grounded and the policy asked again.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from occ4m.executor.binding import CHUNK_S
from occ4m.executor.motion import N_ARM, N_BASE
from occ4m.executor.render import draw_ring
from occ4m.schemas import SKILLS, Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Execution

SHOULDER_KEY = "observation.images.shoulder"
WRIST_KEY = "observation.images.wrist"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
TASK_KEY = "task"
#: the dataset's vector names (`occ4m demos` writes these features; the adapter serves the same)
STATE_NAMES = ["base_x", "base_y", "base_yaw", *(f"joint{i}" for i in range(1, 8)), "finger_l", "finger_r"]
ACTION_NAMES = ["base_x", "base_y", "base_yaw", *(f"joint{i}" for i in range(1, 8)), "gripper"]
STATE_DIM = len(STATE_NAMES)
ACTION_DIM = len(ACTION_NAMES)
#: the skills the learned executor runs (the paper's: one checkpoint for pick and place)
LEARNED_SKILLS = ("pick", "place")
#: action chunks a learned skill runs before it ends (16 s at 0.8 s a chunk)
MAX_CHUNKS = 20


class MappingError(ValueError):
    """An observation or action that does not fit the policy's interface."""


class CheckpointError(ValueError):
    """A `--checkpoint` folder that is not a lerobot policy checkpoint this adapter can serve."""


def _image(rgb: np.ndarray, name: str) -> NDArray[np.float32]:
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        shape = getattr(rgb, "shape", None)
        raise MappingError(
            f"{name} image must be RGB uint8 (H, W, 3), got {getattr(rgb, 'dtype', type(rgb))} {shape}"
        )
    chw = np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32) / 255.0
    return chw[None]


def observation_batch(
    shoulder_rgb: np.ndarray,
    wrist_rgb: np.ndarray,
    qpos: Sequence[float] | np.ndarray,
    skill: str,
    cue_pixel: Sequence[float] | None,
) -> dict[str, Any]:
    """One policy input: the cue ring drawn on the shoulder image, both images as CHW floats, the robot's
    joint state (base 3, arm 7, fingers 2) and the skill word. `cue_pixel` is in the shoulder image's own
    pixels (None: the cue is not in view)."""
    if skill not in SKILLS:
        raise MappingError(f"skill must be one of {list(SKILLS)}, got {skill!r}")
    state = np.asarray(qpos, dtype=np.float64).reshape(-1)
    if state.size != STATE_DIM:
        raise MappingError(f"qpos must have {STATE_DIM} values (base 3, arm 7, fingers 2), got {state.size}")
    if not np.isfinite(state).all():
        raise MappingError("qpos has non-finite values")
    _image(shoulder_rgb, "shoulder")  # validates before drawing
    cued = draw_ring(shoulder_rgb, list(cue_pixel) if cue_pixel is not None else None)
    return {
        SHOULDER_KEY: _image(cued, "shoulder"),
        WRIST_KEY: _image(wrist_rgb, "wrist"),
        STATE_KEY: state.astype(np.float32)[None],
        TASK_KEY: [skill],
    }


def chunk_steps(control_dt: float, chunk_s: float = CHUNK_S) -> int:
    """Control steps of one action chunk (0.8 s at 20 Hz: 16)."""
    return max(1, round(chunk_s / control_dt))


def sim_actions(chunk: Any, steps: int | None = None) -> NDArray[np.float32]:
    """Policy action chunk ([T, 11] or [1, T, 11], numpy or torch) -> the rows `run_actions` executes
    [T', 11] (base 3, arm 7, gripper clipped to [-1, 1]); the first `steps` rows."""
    if hasattr(chunk, "detach"):
        chunk = chunk.detach().float().cpu().numpy()
    a = np.asarray(chunk, dtype=np.float64)
    if a.ndim == 3:
        if a.shape[0] != 1:
            raise MappingError(f"expected one sample, got a batch of {a.shape[0]}")
        a = a[0]
    if a.ndim != 2 or a.shape[1] != ACTION_DIM or a.shape[0] < 1:
        raise MappingError(f"action chunk must be [T, {ACTION_DIM}], got shape {list(a.shape)}")
    if not np.isfinite(a).all():
        raise MappingError("action chunk has non-finite values")
    if steps is not None:
        a = a[:steps]
    out = a.astype(np.float32)
    out[:, N_BASE + N_ARM] = np.clip(out[:, N_BASE + N_ARM], -1.0, 1.0)
    return out


def live_observation(ex: Execution, skill: str) -> dict[str, Any]:
    """The policy input now, from a running Executor: its last shoulder frame and cue, a fresh wrist
    frame, the robot's joint state and the skill word."""
    if ex.last_rgb is None:
        raise MappingError("the executor has not rendered a shoulder frame yet")
    _, wrist = ex.render("wrist")
    pixel = ex.cues[-1].pixel if ex.cues and ex.cues[-1].in_view else None
    return observation_batch(ex.last_rgb, wrist, ex.robot.qpos(), skill, pixel)


def policy_chunk(ex: Execution, skill: str, predict: Callable[[dict[str, Any]], Any]) -> Iterator[Cue]:
    """One action chunk of a learned policy in the live loop: observe, `predict(batch)` a chunk, run its
    first 0.8 s (the cue keeps being reprojected and re-grounded meanwhile), yield the cues."""
    batch = live_observation(ex, skill)
    actions = sim_actions(predict(batch), steps=chunk_steps(ex.dt, ex.config.chunk_s))
    yield from ex.run_actions(actions)


def learned_skill(
    skill: str, predict: Callable[[dict[str, Any]], Any], chunks: int = MAX_CHUNKS
) -> Callable[[Execution], Generator[Cue, None, bool]]:
    """A skill (`occ4m.executor.skills`) run by the policy: `chunks` action chunks with the skill word.
    The policy has no end signal of its own; the skill counts as done after its chunks and the episode's
    outcome is the robot's own evaluation."""

    def run(ex: Execution) -> Generator[Cue, None, bool]:
        for _ in range(chunks):
            yield from policy_chunk(ex, skill, predict)
        ex.notes.checks["policy_chunks"] = chunks
        return True

    return run


def check_checkpoint(path: Path) -> Path:
    """`path` is a lerobot `pretrained_model` folder of a π0.5 policy with weights (or a LoRA adapter) and
    its saved processors; CheckpointError naming what is missing otherwise. lerobot's `from_pretrained`
    goes on with random weights where `model.safetensors` is missing: refused here instead."""
    if not path.is_dir():
        raise CheckpointError(
            f"no such checkpoint folder: {str(path)!r}"
            if not path.exists()
            else f"{str(path)!r} is not a folder"
        )
    config = path / "config.json"
    try:
        kind = json.loads(config.read_text()).get("type")
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{config}: not a lerobot policy config ({exc})") from None
    if kind != "pi05":
        raise CheckpointError(f"{config}: policy type {kind!r}, not 'pi05'")
    if (path / "adapter_config.json").is_file():
        lora_base(path)
    elif not (path / "model.safetensors").is_file():
        raise CheckpointError(f"{path}: no model.safetensors (nor a LoRA adapter_config.json)")
    for name in ("policy_preprocessor.json", "policy_postprocessor.json"):
        if not (path / name).is_file():
            raise CheckpointError(f"{path}: no {name} (lerobot-train saves it beside the weights)")
    return path


def lora_base(path: Path) -> str:
    """The base policy a LoRA checkpoint folder (`lerobot-train --peft.*`) was trained on: its
    adapter_config.json's `base_model_name_or_path`, a hub id or a local folder, which must then hold the
    base's weights; CheckpointError where the adapter's weights or its base are missing."""
    adapter = path / "adapter_config.json"
    try:
        base = json.loads(adapter.read_text()).get("base_model_name_or_path")
    except (OSError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{adapter}: not a peft adapter config ({exc})") from None
    if not isinstance(base, str) or not base:
        raise CheckpointError(
            f"{adapter}: no base_model_name_or_path (the policy the adapter was trained on)"
        )
    if not any((path / f"adapter_model.{ext}").is_file() for ext in ("safetensors", "bin")):
        raise CheckpointError(f"{path}: a LoRA adapter_config.json without its adapter_model.safetensors")
    local = Path(base).expanduser()
    if (local.is_absolute() or local.exists()) and not (local / "model.safetensors").is_file():
        raise CheckpointError(
            f"{adapter}: its base policy {base!r} is not a checkpoint folder with model.safetensors here "
            "(copy the base there, or point base_model_name_or_path at it)"
        )
    return base


def import_pi05() -> Any:
    """lerobot's pi05 policy module; ImportError naming lerobot where it is missing or cannot be imported."""
    try:
        from occ4m import torchvision_compat

        torchvision_compat.declare_missing_ops()
        from lerobot.policies.pi05 import modeling_pi05
    except (ImportError, RuntimeError, TypeError, ValueError, AttributeError) as exc:
        # an import can fail in any of these ways where lerobot meets other versions than its own
        raise ImportError(
            "the π0.5 policy needs occ4m-executor[pi05] (lerobot 0.4.4) and lerobot's transformers branch "
            f"(a GPU host, docs/lerobot.md); lerobot cannot be imported here: {type(exc).__name__}: {exc}"
        ) from exc
    return modeling_pi05


@dataclass
class Pi05Runner:
    """LeRobot's PI05Policy with the pre/post-processors saved in its checkpoint.

    runner = Pi05Runner.load("outputs/pi05_occ4m/checkpoints/last/pretrained_model", device="cuda")
    chunk = runner.predict(observation_batch(...))   # [T, 11] numpy
    """

    policy: Any
    preprocess: Any
    postprocess: Any
    device: str

    @classmethod
    def load(cls, checkpoint: str | Path, device: str = "cuda") -> Pi05Runner:
        """CheckpointError for a folder that is not a π0.5 checkpoint with the dataset's action; ImportError
        naming lerobot where it cannot be imported (on this build machine only its dataset extra is met)."""
        path = check_checkpoint(Path(checkpoint))
        modeling = import_pi05()
        from lerobot.policies.factory import make_pre_post_processors

        if (
            path / "adapter_config.json"
        ).is_file():  # a LoRA checkpoint: loaded as lerobot's make_policy does
            try:
                from peft import PeftConfig, PeftModel
            except ImportError as exc:
                raise ImportError(f"{path} is a LoRA adapter: loading it needs peft ({exc})") from exc
            from lerobot.configs.policies import PreTrainedConfig

            config = PreTrainedConfig.from_pretrained(str(path))
            peft_config = PeftConfig.from_pretrained(str(path))
            base = modeling.PI05Policy.from_pretrained(lora_base(path), config=config)
            policy = PeftModel.from_pretrained(base, str(path), config=peft_config)
        else:
            policy = modeling.PI05Policy.from_pretrained(str(path))
            config = policy.config
        action = config.output_features.get(ACTION_KEY)
        if action is None or tuple(action.shape) != (ACTION_DIM,):
            raise CheckpointError(
                f"{path}: the policy's action is {None if action is None else list(action.shape)}, "
                f"not the {ACTION_DIM} of `occ4m demos` ({', '.join(ACTION_NAMES)})"
            )
        policy = policy.to(device).eval()
        pre, post = make_pre_post_processors(
            config, str(path), preprocessor_overrides={"device_processor": {"device": device}}
        )
        return cls(policy, pre, post, device)

    def predict(self, batch: dict[str, Any]) -> NDArray[np.float64]:
        import torch

        tensors = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in batch.items()}
        with torch.inference_mode():
            chunk = self.policy.predict_action_chunk(self.preprocess(tensors))
            chunk = self.postprocess(chunk)
        return np.asarray(chunk.float().cpu().numpy(), dtype=np.float64).reshape(chunk.shape[-2], -1)
