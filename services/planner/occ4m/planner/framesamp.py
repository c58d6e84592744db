"""FrameSamp, the raw-history baseline (paper Section 3.1, Appendix C "VLM Memory-Baseline Evaluation").

A multimodal model sees K observation frames sampled uniformly over the recorded history (K = 16, 32 or all;
fewer frames than K are all supplied once) with the goal, and answers one object transfer per required
transfer:

    {"pick": [y, x], "place": [y, x] | null, "pick_label": "...", "pick_frame": F, "place_frame": F | null}

with image points normalised to [0, 1000] (y first, as Gemini points) in the frame they name. Frame
constraints are enforced (T4 pick and T1b/T1c place in the final frame, T5 place in the Table-A frame) and
announced with the paper's viewpoint-transfer prompt addendum. Each pixel is back-projected with the named
frame's calibration onto the horizontal plane at the target's height (`occ4m.geometry`); the calibration is
never shown to the model. A malformed or empty answer is a planning failure, not re-prompted.

    result = framesamp_episode(load_episode(path), GeminiModel(), k=32)
    result.plan            # a Plan with point targets (FrameSamp has no tracks)
    result.transfers[0].pick.world

Pure of I/O apart from the one model call; episodes are read duck-typed (`occ4m.recording.Episode`:
``frames`` arrays and ``meta``), so the planner does not depend on the simulator.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from occ4m.geometry import Calibration, back_project_to_plane
from occ4m.planner.errors import BackendError, PlanningError
from occ4m.planner.llm import ChatModel, Image, Part, parse_json
from occ4m.recording import resolve_frame_constraint
from occ4m.schemas import CameraInfo, Plan, PlanStep, Target

#: Normalised image coordinates: [0, NORM] spans the image from edge to edge (Appendix C).
NORM = 1000.0

FrameConstraint = int | Literal["final"] | None


class FrameSampConfig(BaseModel):
    """FrameSamp settings (paper Section 3.1: K = 32 is the principal configuration, K = 16 the ablation)."""

    model_config = ConfigDict(extra="forbid")

    k: int | None = Field(
        32, ge=1, description="frames sampled uniformly; null: every frame (paper: 16, 32, all)"
    )
    camera: str = "shoulder"
    on_violation: Literal["fail", "override"] = Field(
        "fail",
        description="an answer naming another frame than a constraint requires: a planning failure (the "
        "paper's protocol), or read its pixel in the required frame",
    )


SYSTEM_PROMPT = """\
You are the task planner of a robot arm. You see observation frames from the robot's shoulder camera, in time
order, each preceded by its frame identifier. Later frames show the current state; earlier frames show what
happened before (objects may have vanished, moved, been covered or changed).

For every object transfer the goal requires, answer one entry:
{"pick": [y, x], "place": [y, x], "pick_label": "<object class, e.g. red cube>",
 "pick_frame": <frame identifier>, "place_frame": <frame identifier>}
- pick: the image point of the object to pick, in the frame pick_frame;
- place: the image point where it must be put, in the frame place_frame (null, with place_frame null, when
  the goal only asks to pick something up);
- image points are [y, x] normalised to 0-1000 (0 = top/left edge, 1000 = bottom/right edge);
- frame identifiers must be among the supplied ones. You may point in any supplied frame unless told
  otherwise.
List the transfers in the order they should be carried out.
Answer with JSON only: {"transfers": [...]}."""

#: Paper Appendix C, "Viewpoint-transfer prompt addendum" (for T1b and T1c; for T4 it applies to the pick).
ADDENDUM = (
    "You MUST give the {what} point in the CURRENT (last) frame and set {what}_frame = {cur}. Use earlier "
    "frames only to remember the vanished target; do not point to an earlier frame."
)
#: A constraint to a given historical frame (T5: the place on table A, in the Table-A observation).
FIXED_FRAME = "You MUST give the {what} point in frame {frame} and set {what}_frame = {frame}."

RESPONSE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "transfers": {
            "type": "array",
            "minItems": 1,
            "items": {
                "type": "object",
                "properties": {
                    "pick": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
                    "place": {
                        "type": ["array", "null"],
                        "items": {"type": "number"},
                        "minItems": 2,
                        "maxItems": 2,
                    },
                    "pick_label": {"type": "string"},
                    "pick_frame": {"type": "integer"},
                    "place_frame": {"type": ["integer", "null"]},
                },
                "required": ["pick", "pick_label", "pick_frame"],
            },
        }
    },
    "required": ["transfers"],
}


# -- sampling ----------------------------------------------------------------------------------------------


def sample_frames(num_frames: int, k: int | None, required: Sequence[int] = ()) -> list[int]:
    """K frame indices spread uniformly over [0, num_frames - 1], first and last included; every frame when
    there are at most K (or K is None). Frames a constraint names (`required`) are always supplied: each
    replaces the nearest sampled frame that no constraint needs, so the count stays K."""
    if num_frames < 1:
        raise PlanningError("FrameSamp needs at least one observation frame")
    for r in required:
        if not 0 <= r < num_frames:
            raise PlanningError(f"a frame constraint names frame {r}, but the history has {num_frames}")
    if k is None or num_frames <= k:
        return list(range(num_frames))
    picked = sorted({int(v) for v in np.rint(np.linspace(0, num_frames - 1, k))})
    need = sorted(set(required))
    for r in need:
        if r in picked:
            continue
        free = [p for p in picked if p not in need]
        nearest = min(free, key=lambda p: (abs(p - r), p))
        picked[picked.index(nearest)] = r
    return sorted(picked)


def resolve_constraint(constraint: FrameConstraint, num_frames: int) -> int | None:
    """A frame constraint (null, "final" or an index) as a frame index (None: any frame)."""
    try:
        return resolve_frame_constraint(constraint, num_frames)
    except ValueError as exc:
        raise PlanningError(str(exc)) from None


# -- prompt -------------------------------------------------------------------------------------------------


def encode_png(rgb: np.ndarray) -> bytes:
    """An RGB uint8 image as PNG bytes."""
    arr = np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8))
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise PlanningError(f"a frame must be an RGB image [H, W, 3], got shape {arr.shape}")
    ok, buf = cv2.imencode(".png", cv2.cvtColor(arr, cv2.COLOR_RGB2BGR))
    if not ok:
        raise PlanningError("could not encode a frame as PNG")
    return bytes(buf.tobytes())


def constraint_text(pick_frame: int | None, place_frame: int | None, final: int) -> list[str]:
    """The prompt addenda for the constrained frames (paper Appendix C)."""
    out = []
    for what, frame in (("pick", pick_frame), ("place", place_frame)):
        if frame is None:
            continue
        if frame == final:
            out.append(ADDENDUM.format(what=what, cur=frame))
        else:
            out.append(FIXED_FRAME.format(what=what, frame=frame))
    return out


def build_prompt(
    goal: str,
    images: Mapping[int, bytes],
    pick_frame: int | None,
    place_frame: int | None,
    final: int,
) -> list[Part]:
    """Goal, then each sampled frame as "Frame F:" followed by its PNG, then the constraint addenda."""
    parts: list[Part] = [f"Goal: {goal}"]
    for fid in sorted(images):
        parts.append(f"Frame {fid}:")
        parts.append(Image(images[fid], "image/png"))
    ids = ", ".join(str(f) for f in sorted(images))
    tail = f"Supplied frame identifiers: {ids}. The current (last) frame is {final}."
    parts.append(" ".join([tail, *constraint_text(pick_frame, place_frame, final)]))
    return parts


# -- parsing ---------------------------------------------------------------------------------------------------


class TransferAnswer(BaseModel):
    """One transfer as the model answered it (validated: points in [0, 1000], integer frame ids)."""

    model_config = ConfigDict(extra="ignore")

    pick: tuple[float, float]
    place: tuple[float, float] | None = None
    pick_label: str = Field(min_length=1, max_length=128)
    pick_frame: int
    place_frame: int | None = None

    @field_validator("pick", "place")
    @classmethod
    def _normalised(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not all(np.isfinite(c) and 0.0 <= c <= NORM for c in v):
            raise ValueError(f"image points are [y, x] in [0, {NORM:g}], got {list(v)}")
        return v


def parse_answer(text: str, who: str, supplied: Sequence[int]) -> list[TransferAnswer]:
    """The model's transfers, or a PlanningError saying what is wrong (malformed JSON, bad fields, a frame
    that was not supplied, a place without its frame)."""
    data = parse_json(text, who)
    if isinstance(data, dict) and "transfers" in data:
        data = data["transfers"]
    elif isinstance(data, dict) and "pick" in data:
        data = [data]
    if not isinstance(data, list):
        raise BackendError(f"{who} answered {type(data).__name__}, not a list of transfers")
    if not data:
        raise BackendError(f"{who} answered no transfers")
    out: list[TransferAnswer] = []
    for i, item in enumerate(data):
        try:
            t = TransferAnswer.model_validate(item)
        except ValidationError as exc:
            problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors()[:4])
            raise BackendError(f"{who}: transfer {i} does not validate: {problems}") from None
        for name, frame in (("pick_frame", t.pick_frame), ("place_frame", t.place_frame)):
            if frame is not None and frame not in supplied:
                raise PlanningError(f"{who}: transfer {i} names {name} {frame}, which was not supplied")
        if (t.place is None) != (t.place_frame is None):
            raise BackendError(f"{who}: transfer {i} gives place and place_frame only together")
        out.append(t)
    return out


def enforce_constraints(
    transfers: list[TransferAnswer],
    pick_frame: int | None,
    place_frame: int | None,
    who: str,
    on_violation: Literal["fail", "override"] = "fail",
) -> list[TransferAnswer]:
    """Check every transfer's frames against the constraints; "override" reads the point in the required
    frame instead of failing."""
    out = []
    for i, t in enumerate(transfers):
        update: dict[str, int] = {}
        if pick_frame is not None and t.pick_frame != pick_frame:
            if on_violation == "fail":
                raise PlanningError(
                    f"{who}: transfer {i} picks in frame {t.pick_frame}, must be {pick_frame}"
                )
            update["pick_frame"] = pick_frame
        if place_frame is not None and t.place is not None and t.place_frame != place_frame:
            if on_violation == "fail":
                raise PlanningError(
                    f"{who}: transfer {i} places in frame {t.place_frame}, must be {place_frame}"
                )
            update["place_frame"] = place_frame
        out.append(t.model_copy(update=update) if update else t)
    return out


# -- back-projection -------------------------------------------------------------------------------------------


def to_pixel(yx: Sequence[float], width: int, height: int) -> tuple[float, float]:
    """Normalised [y, x] in [0, 1000] (image edges) -> pixel (u, v) with pixel centres at integers."""
    y, x = float(yx[0]), float(yx[1])
    return x / NORM * width - 0.5, y / NORM * height - 0.5


def to_normalised(pixel: Sequence[float], width: int, height: int) -> tuple[float, float]:
    """Pixel (u, v) -> normalised [y, x] in [0, 1000]; the inverse of `to_pixel`."""
    u, v = float(pixel[0]), float(pixel[1])
    return (v + 0.5) / height * NORM, (u + 0.5) / width * NORM


@dataclass(frozen=True)
class GroundedPoint:
    frame: int
    yx: tuple[float, float]
    pixel: tuple[float, float]
    height: float
    world: list[float]


@dataclass(frozen=True)
class GroundedTransfer:
    pick_label: str
    pick: GroundedPoint
    place: GroundedPoint | None


def ground(yx: Sequence[float], frame: int, camera: CameraInfo, height: float, who: str) -> GroundedPoint:
    """Back-project a normalised point of one frame onto the plane z = height with that frame's calibration."""
    pixel = to_pixel(yx, camera.width, camera.height)
    world = back_project_to_plane(pixel, Calibration.from_camera(camera), height)
    if world is None:
        raise PlanningError(
            f"{who}: the point {list(yx)} of frame {frame} does not meet the plane z = {height}"
        )
    return GroundedPoint(frame, (float(yx[0]), float(yx[1])), pixel, height, [float(v) for v in world])


# -- the call -------------------------------------------------------------------------------------------------


@dataclass
class FrameSampResult:
    plan: Plan
    transfers: list[GroundedTransfer]
    frames: list[int]
    answer: str
    prompt: list[Part] = field(repr=False, default_factory=list)


Heights = Sequence[tuple[float, float | None]]


def framesamp(
    goal: str,
    images: Sequence[np.ndarray],
    cameras: Sequence[CameraInfo],
    model: ChatModel,
    *,
    k: int | None = 32,
    pick_frame: FrameConstraint = None,
    place_frame: FrameConstraint = None,
    heights: Heights = (),
    label_heights: Mapping[str, float] | None = None,
    support_z: float = 0.0,
    on_violation: Literal["fail", "override"] = "fail",
) -> FrameSampResult:
    """One FrameSamp call over a recorded history (`images[i]` RGB with calibration `cameras[i]`).

    Target heights (the plane each pixel is back-projected onto) come from `heights` ((pick z, place z) per
    transfer, in order, e.g. the task's target heights), else `label_heights` (pick_label -> centre height;
    place: the picked object's), else `support_z`.
    """
    n = len(images)
    if n != len(cameras):
        raise PlanningError(f"{n} frames but {len(cameras)} calibrations")
    if not goal.strip():
        raise PlanningError("the goal is empty")
    pick_c, place_c = resolve_constraint(pick_frame, n), resolve_constraint(place_frame, n)
    frames = sample_frames(n, k, [f for f in (pick_c, place_c) if f is not None])
    prompt = build_prompt(goal, {f: encode_png(images[f]) for f in frames}, pick_c, place_c, n - 1)
    text = model.generate(SYSTEM_PROMPT, prompt, RESPONSE_SCHEMA)
    who = model.name
    answers = enforce_constraints(parse_answer(text, who, frames), pick_c, place_c, who, on_violation)
    grounded: list[GroundedTransfer] = []
    steps: list[PlanStep] = []
    for i, a in enumerate(answers):
        pick_z, place_z = _heights(i, a.pick_label, heights, label_heights, support_z)
        pick = ground(a.pick, a.pick_frame, cameras[a.pick_frame], pick_z, who)
        place = None
        if a.place is not None and a.place_frame is not None:
            place = ground(a.place, a.place_frame, cameras[a.place_frame], place_z, who)
        grounded.append(GroundedTransfer(a.pick_label, pick, place))
        steps.append(PlanStep(skill="pick", target=Target(point=pick.world)))
        if place is not None:
            steps.append(PlanStep(skill="place", target=Target(point=place.world)))
    plan = Plan(steps=steps, goal=goal, backend=f"framesamp:{who}")
    return FrameSampResult(plan=plan, transfers=grounded, frames=frames, answer=text, prompt=prompt)


def _heights(
    i: int, label: str, heights: Heights, label_heights: Mapping[str, float] | None, support_z: float
) -> tuple[float, float]:
    if i < len(heights):
        pick_z, place_z = heights[i]
        return float(pick_z), float(support_z if place_z is None else place_z)
    z = (label_heights or {}).get(label.strip().lower())
    z = support_z if z is None else support_z + z
    return z, z


def episode_inputs(episode: Any, camera: str = "shoulder") -> tuple[list[np.ndarray], list[CameraInfo]]:
    """Frames and per-frame calibrations of a recorded episode (`occ4m.recording.Episode`)."""
    rgb = episode.frames[f"{camera}_rgb"]
    cams = [CameraInfo.model_validate(episode.camera(i, camera)) for i in range(episode.num_frames)]
    return [rgb[i] for i in range(len(rgb))], cams


def episode_heights(meta: Any) -> list[tuple[float, float | None]]:
    """(pick z, place z) per required transfer: the task's target heights (ground_truth.transfers), used
    only to convert image points to world points, never shown to the model."""
    out: list[tuple[float, float | None]] = []
    for tr in meta.ground_truth["transfers"]:
        place = tr.get("place")
        out.append((float(tr["pick"]["position"][2]), None if place is None else float(place["position"][2])))
    return out


def framesamp_episode(
    episode: Any, model: ChatModel, config: FrameSampConfig | None = None
) -> FrameSampResult:
    """FrameSamp on a recorded episode: its goal, frames, calibrations, frame constraints
    (ground_truth.frame_constraints) and target heights."""
    cfg = config or FrameSampConfig()
    meta = episode.meta
    images, cameras = episode_inputs(episode, cfg.camera)
    fc = meta.ground_truth.get("frame_constraints", {})
    return framesamp(
        meta.goal,
        images,
        cameras,
        model,
        k=cfg.k,
        pick_frame=fc.get("pick_frame"),
        place_frame=fc.get("place_frame"),
        heights=episode_heights(meta),
        label_heights={o.label: o.height_m for o in meta.objects},
        support_z=float(getattr(meta, "support_z", 0.0)),
        on_violation=cfg.on_violation,
    )
