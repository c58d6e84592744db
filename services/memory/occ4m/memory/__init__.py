"""OCC4M memory: persistent world-frame object tracks, relations and the JSON object history (paper
Section 2.2, Appendix A).

`Memory` is the functional core: `step(frame)` folds one `DetectionFrame` into persistent tracks and returns
the events it caused; `snapshot()` is the JSON object history (`MemorySnapshot`). `replay` folds a stream
into a fresh memory, `read_stream` reads a `.jsonl` one, `load_config` a `MemoryConfig` file. A service
holds its memory in a `MemoryStore` (a lock, input counters, update hooks, the snapshot serialised once
per frame), optionally made crash-safe by a `Journal`. Importing the package loads numpy, scipy and the
schemas only: the HTTP façade (`occ4m.memory.api`), the live viewer and the Zenoh shell
(`occ4m.memory.service`) need the `service` extra.

Examples
--------
>>> from occ4m.geometry import look_at
>>> from occ4m.memory import Memory
>>> from occ4m.schemas import DetectionFrame
>>> camera = look_at([0.0, -0.5, 0.6], [0.0, 0.0, 0.0]).to_camera("shoulder")
>>> memory = Memory()
>>> for k, x in enumerate([0.0, 0.0, 0.0, 0.05, 0.1, 0.15, 0.15, 0.15, 0.15]):  # a cube pushed 15 cm
...     events = memory.step(DetectionFrame(t=0.1 * k, frame=k, camera=camera,
...                          detections=[{"label": "red cube", "position": [x, 0.0, 0.02]}]))
>>> [(e.kind, e.t) for e in memory.events_since(0)]  # a track, and an onset, confirmed by a second detection
[('track_created', 0.1), ('motion_onset', 0.5), ('motion_end', 0.8)]
>>> cube = memory.snapshot().objects[0]
>>> cube.id, cube.position, cube.motion_events[0].pre_motion_position, cube.motion_events[0].start
('obj-0', [0.15, 0.0, 0.02], [0.0, 0.0, 0.02], 0.4)
"""

from occ4m.memory.journal import Journal, JournalError
from occ4m.memory.store import MemoryStore, Rejection, Update
from occ4m.memory.stream import BadLine, load_config, parse_frame, read_stream, replay
from occ4m.memory.tracker import FrameRejected, Memory

__all__ = [
    "BadLine",
    "FrameRejected",
    "Journal",
    "JournalError",
    "Memory",
    "MemoryStore",
    "Rejection",
    "Update",
    "load_config",
    "parse_frame",
    "read_stream",
    "replay",
]
