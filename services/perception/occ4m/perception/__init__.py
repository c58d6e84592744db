"""OCC4M perception: text-prompted detectors and pixel-to-world back-projection (paper Section 2.1).

`Perception(config).perceive_frame(rgb, camera, t, frame, depth=None) -> DetectionFrame` is the functional
core; detectors (`OfflineDetector`, the default, and `occ4m.perception.sam3.Sam3Detector`) answer one noun
phrase at a time. torch and transformers are imported only by the SAM 3 adapter.
"""

from occ4m.perception.config import OfflineDetectorConfig, PerceptionConfig, Sam3Config, WorkspaceBounds
from occ4m.perception.detector import Detector, ImageError, Instance
from occ4m.perception.offline import OfflineDetector
from occ4m.perception.pipeline import Perception, build_detector

__all__ = [
    "Detector",
    "ImageError",
    "Instance",
    "OfflineDetector",
    "OfflineDetectorConfig",
    "Perception",
    "PerceptionConfig",
    "Sam3Config",
    "WorkspaceBounds",
    "build_detector",
]
