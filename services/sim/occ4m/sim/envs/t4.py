"""T4 relational persistence: cubes are covered by identical grey covers, which are then shuffled; pick the
cover containing the red cube."""

from __future__ import annotations

import numpy as np
from mani_skill.utils.registration import register_env

from occ4m.sim.envs.base import BaseTaskEnv
from occ4m.sim.envs.objects import COVER_HEIGHT, ObjSpec, cover, cube
from occ4m.sim.envs.script import Script, Timeline, lerp, rounded, sample_positions
from occ4m.sim.envs.success import Grasped
from occ4m.sim.layout import CUBE_HALF, HOME_BASE, in_view

OTHER = ["green", "blue", "yellow", "magenta", "cyan", "orange"]
GOAL = "Pick up the cover that is hiding the red cube."
SWAP_STEP_M = 0.06  # most a cover moves between two frames of a swap: half the memory's 12 cm gate
MIN_SWAP_FRAMES = 5
COVER_SPREAD = (0.15, 0.22)  # least and most distance between two covers' places


def swap_frames(radius: float) -> int:
    """Frames of a half-turn swap of radius ``radius`` such that no cover moves more than SWAP_STEP_M
    between frames (the shuffle is watched, so it must be followable)."""
    n = MIN_SWAP_FRAMES
    while True:
        ang = np.pi * (1 - np.cos(np.linspace(0, np.pi, n + 1))) / 2
        if 2 * radius * np.sin(np.diff(ang).max() / 2) <= SWAP_STEP_M:
            return n
        n += 1


def _rot(v: np.ndarray, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


@register_env("OCC4M-T4-v1", max_episode_steps=500)
class T4Env(BaseTaskEnv):
    """
    **Task Description:**
    Relational persistence. Three cubes (one red) stand on the table; three identical grey covers are
    lowered over them, then two pairs of covers swap places (each swap a half-turn about the pair's
    midpoint, the cubes staying under their covers, slow enough that no cover moves more than 6 cm between
    frames). Goal: pick up the cover that hides the red cube.

    **Randomizations:**
    - the colours of the two other cubes, the positions of the cubes (15-22 cm apart)
    - the two swapped pairs (always distinct, so every cover ends on another cover's place) and the turning
      direction of each swap

    **Success Conditions:**
    - the robot grasps the cover that hides the red cube
    """

    task_name = "T4"

    def object_specs(self) -> list[ObjSpec]:
        return [cube("red")] + [cube(c) for c in OTHER] + [cover(i) for i in range(3)]

    def make_script(self, rng: np.random.Generator) -> Script:
        others = [str(c) for c in rng.choice(OTHER, size=2, replace=False)]
        cubes = ["red_cube"] + [f"{c}_cube" for c in others]
        order = [int(i) for i in rng.permutation(3)]  # cube cubes[k] goes under cover order[k]
        covers = [f"cover_{i}" for i in range(3)]
        names = cubes + covers
        for _ in range(1000):
            xy = sample_positions(rng, 3, (-0.14, 0.1), (-0.2, 0.2), COVER_SPREAD[0])
            spread = max(np.linalg.norm(xy[i] - xy[j]) for i, j in ((0, 1), (0, 2), (1, 2)))
            if spread <= COVER_SPREAD[1] and in_view(HOME_BASE, np.c_[xy, np.zeros(3)], margin=30):
                break
        else:
            raise RuntimeError("T4: could not place the covers")
        tl = Timeline(names)
        for k, n in enumerate(cubes):
            tl.put(n, np.r_[xy[k], CUBE_HALF])
        tl.snap(3)
        cov_of = {cubes[k]: covers[order[k]] for k in range(3)}
        cube_in = {c: k for k, c in enumerate(cubes)}
        ch = COVER_HEIGHT / 2
        cover_pos = {cov_of[c]: np.r_[xy[cube_in[c]], ch] for c in cubes}
        tl.event("covers_appear", objects=covers)
        for c in covers:
            tl.put(c, cover_pos[c] + [0, 0, 0.18])
        tl.snap()
        for k in range(3):
            for c in covers:
                tl.put(c, cover_pos[c] + [0, 0, 0.18 * (1 - (k + 1) / 3)])
            tl.snap()
        for c in cubes:
            tl.event("covered", object=c, cover=cov_of[c])
        tl.snap(2)
        # two distinct swaps compose to a 3-cycle: every cover ends on another cover's place
        pairs = [(0, 1), (0, 2), (1, 2)]
        first = pairs[int(rng.integers(3))]
        second = [p for p in pairs if p != first][int(rng.integers(2))]
        inside = {cov_of[c]: c for c in cubes}
        start_slots = {c: cover_pos[c][:2].copy() for c in covers}
        for a_i, b_i in (first, second):
            a, b = covers[a_i], covers[b_i]
            pa, pb = cover_pos[a][:2], cover_pos[b][:2]
            mid, half = (pa + pb) / 2, (pa - pb) / 2
            sense = float(rng.choice([-1.0, 1.0]))
            tl.event("swap", objects=[a, b])
            n_swap = swap_frames(float(np.linalg.norm(half)))
            for ang in lerp(np.zeros(1), np.array([np.pi]), n_swap):
                qa, qb = mid + _rot(half, sense * ang[0]), mid - _rot(half, sense * ang[0])
                for c, q in ((a, qa), (b, qb)):
                    tl.put(c, np.r_[q, ch])
                    tl.put(inside[c], np.r_[q, CUBE_HALF])
                # exact end places (no rounding drift)
                tl.snap()
            cover_pos[a], cover_pos[b] = np.r_[pb, ch], np.r_[pa, ch]
            for c in (a, b):
                tl.put(c, cover_pos[c])
                tl.put(inside[c], np.r_[cover_pos[c][:2], CUBE_HALF])
            tl.snap()
        tl.snap(2)
        target = cov_of["red_cube"]
        gt = {
            "transfers": [
                {
                    "pick": {"object": target, "label": "grey cover", "position": rounded(cover_pos[target])},
                    "place": None,
                }
            ],
            "identities": {
                "pick": target,
                "contents": {c: inside[c] for c in covers},
                "start_slots": {c: rounded(start_slots[c]) for c in covers},
            },
            "frame_constraints": {"pick_frame": "final", "place_frame": None},
        }
        return tl.script(
            GOAL, gt, Grasped(target), permutation={c: rounded(cover_pos[c][:2]) for c in covers}
        )
