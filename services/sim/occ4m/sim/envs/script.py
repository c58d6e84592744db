"""A seed's scripted observation phase (:class:`Script`) and the helpers that write one frame by frame
(:class:`Timeline`, :func:`sample_positions`, :func:`lerp`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from occ4m.sim.envs.success import Criterion
from occ4m.sim.layout import DT, HOME_BASE


@dataclass
class Script:
    """One seed's observation phase: which objects take part and where everything is in every frame, the
    goal, its ground truth and the task's success criterion."""

    objects: list[str]
    base: np.ndarray  # [N, 3] x, y, yaw
    positions: np.ndarray  # [N, M, 3] object centres; NaN where the object is not in the scene (parked)
    goal: str
    ground_truth: dict[str, Any]
    success: Criterion
    events: list[dict[str, Any]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)  # further episode.json fields of the task

    @property
    def num_frames(self) -> int:
        return int(self.base.shape[0])


def sample_positions(
    rng: np.random.Generator,
    n: int,
    xlim: tuple[float, float],
    ylim: tuple[float, float],
    min_dist: float,
    avoid: list[np.ndarray] | None = None,
    offset: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """n planar points in a box, pairwise (and from ``avoid``) at least ``min_dist`` apart."""
    for _ in range(2000):
        pts: list[np.ndarray] = []
        others = [np.asarray(a)[:2] for a in (avoid or [])]
        for _ in range(n * 50):
            p = np.array([rng.uniform(*xlim) + offset[0], rng.uniform(*ylim) + offset[1]])
            if all(np.linalg.norm(p - q) >= min_dist for q in pts + others):
                pts.append(p)
                if len(pts) == n:
                    return np.stack(pts)
    raise RuntimeError("could not place objects")


def lerp(a: np.ndarray, b: np.ndarray, n: int) -> list[np.ndarray]:
    """n steps from a (exclusive) to b (inclusive), smooth in time."""
    s = (1 - np.cos(np.linspace(0, np.pi, n + 1)[1:])) / 2
    return [a + (b - a) * si for si in s]


def rounded(x: np.ndarray | list[float]) -> list[float]:
    """Coordinates as episode.json records them (5 decimals: 10 µm)."""
    return [round(float(v), 5) for v in np.asarray(x).ravel()]


def planar(p: np.ndarray | list[float]) -> tuple[float, float]:
    """The (x, y) of a point, rounded as :func:`rounded`."""
    x, y = rounded(np.asarray(p)[:2])
    return x, y


class Timeline:
    """Builds a Script frame by frame: ``cur`` holds the current object centres (None = absent)."""

    def __init__(self, names: list[str], base: tuple[float, float, float] = HOME_BASE) -> None:
        self.names = names
        self.cur: dict[str, np.ndarray | None] = {n: None for n in names}
        self.base = np.asarray(base, dtype=float)
        self.frames_pos: list[np.ndarray] = []
        self.frames_base: list[np.ndarray] = []
        self.events: list[dict[str, Any]] = []

    def put(self, name: str, xyz: np.ndarray | None) -> None:
        self.cur[name] = None if xyz is None else np.asarray(xyz, dtype=float).copy()

    def event(self, kind: str, **kw: Any) -> None:
        frame = len(self.frames_pos)
        self.events.append({"frame": frame, "t": round(frame * DT, 6), "kind": kind, **kw})

    def snap(self, times: int = 1) -> None:
        for _ in range(times):
            pos = np.full((len(self.names), 3), np.nan)
            for i, n in enumerate(self.names):
                p = self.cur[n]
                if p is not None:
                    pos[i] = p
            self.frames_pos.append(pos)
            self.frames_base.append(self.base.copy())

    @property
    def frame(self) -> int:
        """Index of the next frame."""
        return len(self.frames_pos)

    def script(self, goal: str, ground_truth: dict[str, Any], success: Criterion, **extra: Any) -> Script:
        return Script(
            objects=self.names,
            base=np.stack(self.frames_base),
            positions=np.stack(self.frames_pos),
            goal=goal,
            ground_truth=ground_truth,
            success=success,
            events=self.events,
            extra=extra,
        )
