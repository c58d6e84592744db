"""Privileged views of a recorded episode, from simulator state (no ManiSkill: numpy and pydantic only).

- :func:`oracle_frames`: the "oracle memory" input, one :class:`~occ4m.schemas.DetectionFrame` per
  recorded frame with a perfect detection of every object present and visible in the camera (true world
  centre, its pixel by the frame's own calibration, score 1.0). Fed to the memory it isolates the memory
  from perception errors.
- :func:`ground_truth_points`: the required pick and place world points of an episode (paper Appendix C,
  Table 4), one :class:`TransferTarget` per object transfer in plan order, for the memory metric.

    episode = load_episode(path)
    for frame in oracle_frames(episode):
        memory.update(frame)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from occ4m.geometry import Calibration, in_image, project_points
from occ4m.recording import Episode, resolve_frame_constraint
from occ4m.schemas import CameraInfo, Detection, DetectionFrame


def camera_info(episode: Episode, frame: int, camera: str = "shoulder") -> CameraInfo:
    """The wire CameraInfo of one recorded frame (calibration exactly as recorded)."""
    return CameraInfo.model_validate(episode.camera(frame, camera))


def visible_mask(episode: Episode, camera: str = "shoulder") -> np.ndarray:
    """[N, M] bool: object m present and visible in ``camera`` at frame n.

    For the shoulder camera this is the recorded ``object_visible`` (enough pixels of the object in the
    rendered segmentation, so occlusion counts, e.g. a cube under a cover is not visible). Other cameras
    have no recorded visibility: there an object counts as visible when it is present and its centre
    projects in front of the camera and inside the image (no occlusion test).
    """
    present = episode.frames["object_present"].astype(bool)
    if camera == "shoulder":
        return present & episode.frames["object_visible"].astype(bool)
    n, m = present.shape
    out = np.zeros((n, m), dtype=bool)
    width, height = episode.meta.cameras[camera]["width"], episode.meta.cameras[camera]["height"]
    for i in range(n):
        calib = Calibration(
            K=episode.frames[f"{camera}_K"][i].astype(np.float64),
            world_to_camera=episode.frames[f"{camera}_world_to_camera"][i].astype(np.float64),
            width=width,
            height=height,
        )
        pix, depth = project_points(episode.frames["object_poses"][i, :, :3], calib)
        for j in range(m):
            out[i, j] = present[i, j] and depth[j] > 0 and in_image(pix[j], width, height)
    return out


def oracle_frames(episode: Episode, camera: str = "shoulder") -> list[DetectionFrame]:
    """One DetectionFrame per recorded frame: a detection (label, true world centre, its pixel, score 1.0)
    for every object present and visible in ``camera`` (see :func:`visible_mask`), in episode.json's
    object order. Times and frame indices are the recording's."""
    if f"{camera}_K" not in episode.frames:
        raise ValueError(f"episode {episode.path} has no camera {camera!r}")
    labels = [o.label for o in episode.meta.objects]
    mask = visible_mask(episode, camera)
    poses = episode.frames["object_poses"]
    times = episode.frames["t"]
    out: list[DetectionFrame] = []
    for i in range(episode.num_frames):
        info = camera_info(episode, i, camera)
        calib = Calibration.from_camera(info)
        centres = poses[i, :, :3].astype(np.float64)
        pix, _ = project_points(centres, calib)
        dets = [
            Detection(
                label=labels[j],
                position=[float(v) for v in centres[j]],
                score=1.0,
                pixel=[float(v) for v in pix[j]] if np.isfinite(pix[j]).all() else None,
            )
            for j in range(len(labels))
            if mask[i, j]
        ]
        out.append(DetectionFrame(t=float(times[i]), frame=i, camera=info, detections=dets))
    return out


@dataclass(frozen=True)
class TargetPoint:
    """A required target: world point [x, y, z] (the memory metric uses x, y) and what it refers to.

    ``object``: the simulator name of the object (pick) or the reference (place: the object whose
    remembered location it is, or a fixture such as a bin); ``label``: the semantic class to pick, if any;
    ``frame``: the frame index the prediction must be grounded in (None: any frame).
    """

    position: tuple[float, float, float]
    object: str
    label: str | None = None
    what: str | None = None
    frame: int | None = None

    @property
    def xy(self) -> tuple[float, float]:
        return self.position[0], self.position[1]


@dataclass(frozen=True)
class TransferTarget:
    """One required object transfer. ``place`` is None for pick-only tasks (T4). ``scored``: the targets
    of this transfer that enter the memory metric (``("pick", "place")``, ``("pick",)`` for T4 and T6,
    whose bins are fixed task geometry). ``info``: task-specific facts of the pick (e.g. T6
    ``original_color``)."""

    pick: TargetPoint
    place: TargetPoint | None
    scored: tuple[str, ...]
    info: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def ground_truth_points(episode: Episode) -> list[TransferTarget]:
    """The ground-truth pick and place points of every required transfer, in plan order (episode.json's
    ``ground_truth.transfers``), with the frame constraints resolved to frame indices."""
    gt = episode.meta.ground_truth
    n = episode.num_frames
    fc = gt.get("frame_constraints", {})
    pick_frame = resolve_frame_constraint(fc.get("pick_frame"), n)
    place_frame = resolve_frame_constraint(fc.get("place_frame"), n)
    pick_only = gt.get("scored") == "pick"
    out: list[TransferTarget] = []
    for tr in gt["transfers"]:
        p = tr["pick"]
        pick = TargetPoint(
            position=(float(p["position"][0]), float(p["position"][1]), float(p["position"][2])),
            object=str(p["object"]),
            label=str(p["label"]),
            frame=pick_frame,
        )
        place: TargetPoint | None = None
        if tr.get("place") is not None:
            q = tr["place"]
            place = TargetPoint(
                position=(float(q["position"][0]), float(q["position"][1]), float(q["position"][2])),
                object=str(q["reference"]),
                what=q.get("what"),
                frame=place_frame,
            )
        scored = ("pick",) if (place is None or pick_only) else ("pick", "place")
        info = {k: v for k, v in p.items() if k not in ("object", "label", "position")}
        out.append(TransferTarget(pick=pick, place=place, scored=scored, info=info))
    return out


def replay_detections(episode: Episode, camera: str = "shoulder") -> list[tuple[int, DetectionFrame]]:
    """The memory viewer's "ground_truth" replay source (entry point ``occ4m.replay_detections``)."""
    return list(enumerate(oracle_frames(episode, camera), start=1))
