"""The memory's output, byte for byte, on varied generated streams and the bundled example stream.

`snapshot_digests.json` holds, per association rule (`MemoryConfig.tracking`) and stream, a SHA-256 over
every frame's snapshot JSON and the JSON of the events the frame caused (or the rejection). The `paper`
digests were recorded from the update step as it stood before it was reworked for speed
(bench/memory_update.py) and have not changed since: the paper's rule is kept byte for byte. The
`uncertainty-aware` digests were re-recorded when its confirmation changed (a gate of `confirm_sigmas` x
`position_sigma_m`, a count kept across `confirm_max_misses` missed frames, no confirmation beside a confirmed
twin), and again when its records gained `covariance` and `containment` (every other field of every frame's
snapshot, and every event, unchanged), and again when it learned to work under the detector's noise (a
cover settled within that gate, a tentative track restarting at an inconsistent detection, a motion onset
confirmed by `confirm_hits` detections, containment judged at every miss of an object without an edge and from
its rest pose). Any change in what the memory reports changes a digest.
The streams exercise every rule: ambiguous same-class pieces (Hungarian), new tracks, misses in and out
of view, containment under moving covers and reappearance, motion onsets and ends, repeated, subnormal
and long time steps, rejected frames, the k-d tree candidate path, and image-plane coordinates.

After an intended change of behaviour, regenerate with
`.venv/bin/python services/memory/tests/test_snapshot_digests.py > services/memory/tests/snapshot_digests.json`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from occ4m.geometry import look_at
from occ4m.memory import tracker
from occ4m.memory.tracker import Memory
from occ4m.schemas import DetectionFrame, MemoryConfig, MemoryEvent

HERE = Path(__file__).parent
DIGESTS = HERE / "snapshot_digests.json"
EXAMPLE = HERE.parents[2] / "examples" / "shuffle.jsonl"
LABELS = ["red cube", "green cube", "grey cover", "yellow marker"]

#: name -> (seed, objects, frames, coordinates)
TRACKING = ("paper", "uncertainty-aware")
STREAMS: dict[str, tuple[int, int, int, str]] = {
    **{f"varied-{s}": (s, 4 + 3 * s, 90, "world") for s in range(6)},
    "crowded": (11, 90, 12, "world"),  # 90 x 80 pairs: the k-d tree path
    "image-0": (21, 6, 60, "image"),
    "image-1": (22, 9, 60, "image"),
}


def _camera(eye: list[float], target: list[float]) -> dict[str, Any]:
    """A 224x224 pinhole looking from `eye` at `target`, as JSON."""
    return look_at(eye, target).to_camera("shoulder").model_dump(mode="json")


CAMERAS = [
    _camera([0.0, -0.5, 0.6], [0.0, 0.0, 0.0]),
    _camera([0.9, -0.5, 0.6], [0.9, 0.0, 0.0]),
    _camera([0.0, 0.0, 0.8], [0.0, 0.3, 0.0]),
]


def generated_stream(seed: int, objects: int, frames: int, coordinates: str) -> list[dict[str, Any]]:
    """Frames as JSON-ready dicts: objects that rest, move, hide (carried by a nearby cover while hidden),
    come back, stray detections, three camera poses, and irregular time steps."""
    rng = np.random.default_rng(seed)
    labels = [LABELS[i] for i in rng.choice(len(LABELS), objects, p=[0.35, 0.2, 0.3, 0.15])]
    spread = 0.3 if objects < 40 else 1.2
    pos = np.column_stack([rng.uniform(-spread, spread, (objects, 2)), np.full(objects, 0.02)])
    for i in range(1, objects, 3):  # same-class neighbours within the gate: ambiguous pieces
        labels[i], pos[i, :2] = labels[i - 1], pos[i - 1, :2] + rng.uniform(-0.06, 0.06, 2)
    vel = np.zeros((objects, 3))
    moving_until = np.zeros(objects, int)
    hidden_until = np.zeros(objects, int)
    carrier = np.full(objects, -1)
    camera, t, out = CAMERAS[0], 0.0, []
    for k in range(frames):
        step = rng.choice([0.1] * 12 + [0.0, 5e-324, 0.03, 0.9])
        t = t + float(step) if k else 0.0
        if rng.random() < 0.05:
            camera = CAMERAS[int(rng.integers(len(CAMERAS)))]
        for i in range(objects):
            if moving_until[i] <= k and rng.random() < 0.03:
                moving_until[i] = k + int(rng.integers(2, 9))
                vel[i, :2] = rng.uniform(-0.04, 0.04, 2)
            if hidden_until[i] <= k and labels[i] != "grey cover" and rng.random() < 0.04:
                hidden_until[i] = k + int(rng.integers(1, 15))
                covers = [c for c in range(objects) if labels[c] == "grey cover"]
                near = [c for c in covers if np.hypot(*(pos[c, :2] - pos[i, :2])) < 0.15]
                carrier[i] = near[0] if near else -1
        pos += np.where((moving_until > k)[:, None], vel, 0.0)
        for i in np.flatnonzero((hidden_until > k) & (carrier >= 0)):
            pos[i] = pos[carrier[i]]
        detected = (hidden_until <= k) & (rng.random(objects) < 0.9)
        noisy = pos + rng.normal(0.0, 0.002, pos.shape) * [1, 1, 0]
        dets = [(labels[i], noisy[i]) for i in np.flatnonzero(detected)]
        if rng.random() < 0.1:  # a stray detection
            dets.append((LABELS[int(rng.integers(len(LABELS)))], rng.uniform(-spread, spread, 3)))
        order = rng.permutation(len(dets))
        detections = []
        for j in order.tolist():
            label, p = dets[j]
            x, y, z = (round(float(v), 6) for v in p)
            pixel = [round((x + 0.5) * 224, 3), round((y + 0.5) * 224, 3)] if coordinates == "image" else None
            detections.append({"label": label, "position": [x, y, z], "pixel": pixel})
        frame_t = t if rng.random() > 0.02 else max(t - 0.5, 0.0) / 2  # now and then time going backwards
        out.append({"t": frame_t, "frame": k, "camera": camera, "detections": detections})
    return out


def digest(
    memory_type: Callable[[MemoryConfig], Any],
    frames: list[dict[str, Any]],
    coordinates: str,
    tracking: str = "paper",
) -> str:
    memory = memory_type(MemoryConfig.model_validate({"coordinates": coordinates, "tracking": tracking}))
    h = hashlib.sha256()
    for raw in frames:
        try:
            events = memory.step(DetectionFrame.model_validate(raw))
        except ValueError as err:  # FrameRejected
            h.update(f"rejected: {err}\n".encode())
        else:
            for event in events:
                h.update(event.model_dump_json().encode() + b"\n")
        h.update(memory.snapshot_json() + b"\n")
    return h.hexdigest()


def all_digests(memory_type: Callable[[MemoryConfig], Any]) -> dict[str, dict[str, str]]:
    example = [json.loads(line) for line in EXAMPLE.read_text().splitlines() if line.strip()]
    out: dict[str, dict[str, str]] = {}
    for tracking in TRACKING:
        out[tracking] = {
            name: digest(memory_type, generated_stream(*spec), spec[3], tracking)
            for name, spec in STREAMS.items()
        }
        out[tracking]["examples/shuffle.jsonl"] = digest(memory_type, example, "world", tracking)
    return out


@pytest.mark.parametrize("tracking", TRACKING)
@pytest.mark.parametrize("name", [*STREAMS, "examples/shuffle.jsonl"])
def test_snapshots_and_events_are_byte_identical_to_the_recorded_digests(name: str, tracking: str) -> None:
    expected = json.loads(DIGESTS.read_text())[tracking][name]
    if name in STREAMS:
        got = digest(Memory, generated_stream(*STREAMS[name]), STREAMS[name][3], tracking)
    else:
        example = [json.loads(line) for line in EXAMPLE.read_text().splitlines() if line.strip()]
        got = digest(Memory, example, "world", tracking)
    assert got == expected, f"the memory's output on {name} under the {tracking} rule changed"


@pytest.mark.parametrize("tracking", TRACKING)
def test_the_generated_streams_exercise_every_rule(monkeypatch: pytest.MonkeyPatch, tracking: str) -> None:
    """Guards the digests' reach: together the streams drive every rule and both candidate paths, and
    under the uncertainty-aware rule tentative tracks and pending containment edges."""
    calls = {"linear_sum_assignment": 0, "cKDTree": 0}

    def counted(name: str) -> Callable[..., Any]:
        real = getattr(tracker, name)

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            calls[name] += 1
            return real(*args, **kwargs)

        return wrapper

    for name in calls:
        monkeypatch.setattr(tracker, name, counted(name))
    kinds: set[str] = set()
    states: set[str] = set()
    rejected = tentative = pending = 0
    for seed, objects, frames, coordinates in STREAMS.values():
        memory = Memory(MemoryConfig.model_validate({"coordinates": coordinates, "tracking": tracking}))
        for raw in generated_stream(seed, objects, frames, coordinates):
            try:
                kinds.update(e.kind for e in memory.step(DetectionFrame.model_validate(raw)))
            except tracker.FrameRejected:
                rejected += 1
            snapshot = memory.snapshot()
            states.update(o.state for o in snapshot.objects)
            tentative += len(snapshot.tentative)
            pending += len(memory._table.pending)
    assert kinds == {"track_created", "reappearance", "motion_onset", "motion_end", "containment"}
    assert states == {"visible", "missing", "out_of_view"}
    assert rejected > 0 and calls["linear_sum_assignment"] > 0 and calls["cKDTree"] > 0
    assert (tentative > 0 and pending > 0) == (tracking == "uncertainty-aware")


def test_events_are_the_instances_model_construct_and_validation_give() -> None:
    memory = Memory()
    events = [e for raw in generated_stream(3, 13, 40, "world")[:40] for e in _steps(memory, raw)]
    assert events
    for event in events:
        fields = event.model_dump()
        assert event == MemoryEvent.model_construct(**fields) == MemoryEvent.model_validate(fields)
        assert event.model_fields_set == MemoryEvent.model_construct(**fields).model_fields_set
        assert event.model_copy(update={"seq": 0}).seq == 0 and event.model_dump_json()


def _steps(memory: Memory, raw: dict[str, Any]) -> list[Any]:
    try:
        return memory.step(DetectionFrame.model_validate(raw))
    except tracker.FrameRejected:
        return []


if __name__ == "__main__":
    print(json.dumps(all_digests(Memory), indent=2))
