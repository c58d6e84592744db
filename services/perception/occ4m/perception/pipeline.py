"""The perception core: one RGB frame and its calibration in, one DetectionFrame out.

`Perception.perceive_frame` is the pure function the service shell calls per camera frame, and the
offline `occ4m perceive` runs per recorded frame. It queries the detector once per noun phrase of the
vocabulary, keeps one answer per object across phrases, back-projects every instance to the world frame
(ray and plane at the class's height, or measured depth) and rejects what lies outside the workspace.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from occ4m.geometry import Calibration, back_project_to_plane
from occ4m.perception.config import PerceptionConfig
from occ4m.perception.detector import Detector, ImageError, Instance, RGBImage, as_rgb, suppress
from occ4m.perception.offline import OfflineDetector
from occ4m.perception.world import as_depth, depth_point, plane_point
from occ4m.schemas import CameraInfo, Detection, DetectionFrame

#: Decimals kept in the stream: 0.1 mm and 0.01 px are far below what a 224-pixel camera resolves.
POSITION_DECIMALS = 4
PIXEL_DECIMALS = 2


def build_detector(config: PerceptionConfig) -> Detector:
    """The detector named by the config."""
    if config.detector == "sam3":
        from occ4m.perception.sam3 import Sam3Detector  # torch: only on a host that chose SAM 3 (extra sam3)

        return Sam3Detector.from_pretrained(config.sam3)
    return OfflineDetector(config.offline)


class Perception:
    """Detector + back-projection, built from a PerceptionConfig.

    `vocabulary` (noun phrases) comes from the config or, when the config has none, from the caller
    (e.g. an episode's `vocabulary`); `object_heights` maps a label to the object's height in metres (the
    episode's `height_m`), from which the plane height of a class without a configured one follows.
    """

    def __init__(
        self,
        config: PerceptionConfig | None = None,
        *,
        vocabulary: Sequence[str] | None = None,
        object_heights: Mapping[str, float] | None = None,
        detector: Detector | None = None,
    ) -> None:
        self.config = config or PerceptionConfig()
        phrases = self.config.vocabulary if self.config.vocabulary is not None else vocabulary
        if not phrases:
            raise ValueError("perception needs a vocabulary: noun phrases in the config or from the episode")
        self.vocabulary = list(dict.fromkeys(" ".join(p.split()) for p in phrases))
        self.detector = detector if detector is not None else build_detector(self.config)
        supports = getattr(self.detector, "supports", None)
        if supports is not None:
            unknown = [p for p in self.vocabulary if not supports(p)]
            if unknown:
                why = getattr(self.detector, "why_not", None)
                reason = f": {why(unknown[0])}" if why is not None else ""
                raise ValueError(
                    f"detector {type(self.detector).__name__} cannot read phrases {unknown}{reason}"
                )
        heights = dict(object_heights or {})
        self.plane_z = {p: self.config.plane_height(p, heights.get(p)) for p in self.vocabulary}
        self.top_z = {p: self.config.top_height(p, heights.get(p)) for p in self.vocabulary}

    def instances(self, rgb: RGBImage) -> list[Instance]:
        """Every instance of every phrase, one per object (cross-class suppression), best first."""
        answers = self.detector.detect_all(rgb, self.vocabulary)
        found = [i for insts in answers.values() for i in insts if i.score >= self.config.min_score]
        return suppress(found, self.config.cross_label_iou)

    def world_point(
        self, inst: Instance, calib: Calibration, depth_m: np.ndarray | None = None
    ) -> np.ndarray | None:
        """The instance's world point: measured depth when there is a depth image, else the ray of its top
        face's centre cut with the top plane (z set back to the centre plane), else the ray of its
        centroid cut with its class's centre plane (paper Section 2.1)."""
        if depth_m is not None:
            point = depth_point(inst, depth_m, calib)
            if point is not None:
                return point
        centre_z = self.plane_z.get(inst.label, self.config.support_z + self.config.default_height)
        if inst.top is not None and self.config.use_top_faces:
            top_z = self.top_z.get(inst.label, self.config.top_height(inst.label))
            top = back_project_to_plane(inst.top, calib, top_z)
            if top is not None:
                return np.array([top[0], top[1], centre_z])
        return plane_point(inst, calib, centre_z)

    def perceive_frame(
        self,
        rgb: RGBImage,
        camera: CameraInfo,
        t: float,
        frame: int,
        depth: np.ndarray | None = None,
    ) -> DetectionFrame:
        """Detections of one frame in the world frame. Raises ImageError for an unusable image (wrong
        shape or dtype, size not the camera's); a valid image with no object gives no detections."""
        image = as_rgb(rgb)
        if image.shape[:2] != (camera.height, camera.width):
            raise ImageError(
                f"image is {image.shape[1]}x{image.shape[0]} but camera {camera.name!r} is "
                f"{camera.width}x{camera.height}"
            )
        calib = Calibration.from_camera(camera)
        depth_m = None
        if depth is not None:
            depth_m = as_depth(depth, camera.width, camera.height, self.config.depth_scale)
        detections = []
        for inst in self.instances(image):
            point = self.world_point(inst, calib, depth_m)
            if point is None or not np.isfinite(point).all():
                continue
            position = [round(float(c), POSITION_DECIMALS) for c in point]
            if not self.config.workspace.contains(position):
                continue
            detections.append(
                Detection(
                    label=inst.label,
                    position=position,
                    score=round(inst.score, 4),
                    pixel=[round(inst.pixel[0], PIXEL_DECIMALS), round(inst.pixel[1], PIXEL_DECIMALS)],
                )
            )
        detections.sort(key=lambda d: (d.label, d.position))
        return DetectionFrame(t=float(t), frame=int(frame), camera=camera, detections=detections)
