"""Perception against a recording's ground truth (tests, `bench/perception.py`, unseen-seed checks).

The ray-plane back-projection of paper Section 2.1 is exact only for an object resting at its class's
height and seen whole, so the planar-error bound applies to *evaluable* objects: present and visible,
resting (centre within `rest_tol_m` of its resting height), its whole footprint inside the image, and
nothing hovering over it. Every detection, evaluable object or not, must be *explained*: it lies on a
present object of its label (near its projected centre in the image, or near its true position on the
plane). Anything else — a detection on the robot, the table or the floor — is a false positive.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from occ4m.geometry import Calibration, project_points
from occ4m.recording import Episode
from occ4m.schemas import CameraInfo, DetectionFrame

#: Half width (m) of the largest object of the suite (a cover: 3.6 cm, a sign: 4 cm), with a margin.
FOOTPRINT_HALF_M = 0.045


@dataclass(frozen=True)
class ObjectView:
    """One object of one frame: where it truly is and whether the planar bound applies to it."""

    name: str
    label: str
    position: tuple[float, float, float]
    pixel: tuple[float, float]
    visible: bool
    evaluable: bool


@dataclass
class FrameScore:
    frame: int
    errors: dict[str, float] = field(default_factory=dict)  # evaluable object -> planar error (m)
    missed: list[str] = field(default_factory=list)  # evaluable, no detection of its label within bound
    duplicated: list[str] = field(default_factory=list)  # more than one detection of its label within bound
    mislabelled: list[str] = field(default_factory=list)  # another label's detection on it
    unexplained: list[str] = field(default_factory=list)  # detections on no present object of their label


@dataclass
class EpisodeScore:
    name: str
    frames: list[FrameScore]

    @property
    def errors(self) -> list[float]:
        return [e for f in self.frames for e in f.errors.values()]

    def problems(self) -> list[str]:
        out = []
        for f in self.frames:
            for kind in ("missed", "duplicated", "mislabelled", "unexplained"):
                out += [f"{self.name} frame {f.frame}: {kind} {what}" for what in getattr(f, kind)]
        return out


def object_views(
    episode: Episode,
    frame: int,
    camera: str = "shoulder",
    rest_tol_m: float = 0.005,
    hover_radius_m: float = 0.08,
) -> list[ObjectView]:
    """Ground truth of one frame, each present object with its evaluability (see the module docstring)."""
    meta, fr = episode.meta, episode.frames
    calib = Calibration.from_camera(CameraInfo.model_validate(episode.camera(frame, camera)))
    poses = fr["object_poses"][frame][:, :3].astype(np.float64)
    present = fr["object_present"][frame]
    visible = fr["object_visible"][frame] & present if camera == "shoulder" else present
    centres, _ = project_points(poses, calib)
    views = []
    for j, obj in enumerate(meta.objects):
        if not present[j]:
            continue
        p = poses[j]
        resting = abs(p[2] - (meta.support_z + obj.height_m)) <= rest_tol_m
        hovered = any(
            k != j
            and present[k]
            and poses[k, 2] > p[2] + 0.02
            and np.hypot(*(poses[k, :2] - p[:2])) < hover_radius_m
            for k in range(len(meta.objects))
        )
        r = FOOTPRINT_HALF_M
        corners = np.array(
            [
                (p[0] + dx, p[1] + dy, z)
                for dx in (-r, r)
                for dy in (-r, r)
                for z in (meta.support_z, meta.support_z + 2 * obj.height_m)
            ]
        )
        pix, depth = project_points(corners, calib)
        whole = bool(
            (depth > 0).all()
            and np.isfinite(pix).all()
            and (pix[:, 0] >= 1).all()
            and (pix[:, 0] <= calib.width - 2).all()
            and (pix[:, 1] >= 1).all()
            and (pix[:, 1] <= calib.height - 2).all()
        )
        views.append(
            ObjectView(
                name=obj.name,
                label=obj.label,
                position=(float(p[0]), float(p[1]), float(p[2])),
                pixel=(float(centres[j, 0]), float(centres[j, 1])),
                visible=bool(visible[j]),
                evaluable=bool(visible[j] and resting and whole and not hovered),
            )
        )
    return views


def score_frame(
    detections: DetectionFrame,
    views: list[ObjectView],
    bound_m: float = 0.02,
    explain_px: float = 12.0,
    explain_m: float = 0.05,
) -> FrameScore:
    """Match one frame's detections to its ground truth (see the module docstring)."""
    score = FrameScore(frame=detections.frame)
    dets = detections.detections
    for v in views:
        if not v.evaluable:
            continue
        near = [
            (float(np.hypot(d.position[0] - v.position[0], d.position[1] - v.position[1])), d) for d in dets
        ]
        mine = sorted(e for e, d in near if d.label == v.label and e <= bound_m)
        others = [d.label for e, d in near if d.label != v.label and e <= bound_m]
        if not mine:
            score.missed.append(v.name)
        else:
            score.errors[v.name] = mine[0]
            if len(mine) > 1:
                score.duplicated.append(v.name)
        if others:
            score.mislabelled.append(f"{v.name} as {sorted(set(others))}")
    for d in dets:
        explained = False
        for v in views:
            if v.label != d.label:
                continue
            planar = np.hypot(d.position[0] - v.position[0], d.position[1] - v.position[1])
            pixel_off = (
                np.hypot(d.pixel[0] - v.pixel[0], d.pixel[1] - v.pixel[1]) if d.pixel is not None else np.inf
            )
            if planar <= explain_m or pixel_off <= explain_px:
                explained = True
                break
        if not explained:
            score.unexplained.append(f"{d.label} at pixel {d.pixel} world {d.position}")
    return score


def score_episode(
    episode: Episode, stream: Iterable[DetectionFrame], camera: str = "shoulder"
) -> EpisodeScore:
    name = f"{episode.meta.task}_{episode.meta.seed}"
    return EpisodeScore(
        name=name, frames=[score_frame(df, object_views(episode, df.frame, camera)) for df in stream]
    )
