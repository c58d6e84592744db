"""A contact sheet of recorded observation phases: one row per episode, shoulder frames at the start, just
before each scripted event and at the end, labelled with task, frame and event (numpy and Pillow only).

    .venv/bin/python scripts/sim_contact_sheet.py DIR [--seed 0] [--out docs/sim_tasks.png]

DIR holds ``<task>_<seed>/`` recordings (``occ4m record``); one seed per task is shown.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from occ4m.recording import list_episodes, load_episode

COLUMNS = 6
SIZE = 224
LABEL_H = 16


def key_frames(events: list[dict[str, object]], n: int) -> list[tuple[int, str]]:
    """First frame, the last frame before each scripted event, last frame; at most COLUMNS, evenly kept."""
    picks: dict[int, str] = {0: "start"}
    for e in events:
        f = int(str(e["frame"])) - 1
        if f > 0:
            picks.setdefault(f, f"before {e['kind']}")
    picks.setdefault(n - 1, "end")
    items = sorted(picks.items())
    if len(items) > COLUMNS:
        keep = np.linspace(0, len(items) - 1, COLUMNS).round().astype(int)
        items = [items[i] for i in keep]
    return items


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/sim_tasks.png"))
    args = ap.parse_args()
    episodes = [load_episode(p) for p in list_episodes(args.dir) if p.name.endswith(f"_{args.seed}")]
    if not episodes:
        raise SystemExit(f"no recordings of seed {args.seed} in {args.dir}")
    sheet = Image.new("RGB", (COLUMNS * SIZE, len(episodes) * (SIZE + LABEL_H)), "white")
    draw = ImageDraw.Draw(sheet)
    for row, ep in enumerate(episodes):
        y = row * (SIZE + LABEL_H)
        for col, (frame, what) in enumerate(key_frames(ep.meta.events, ep.num_frames)):
            sheet.paste(Image.fromarray(ep.frames["shoulder_rgb"][frame]), (col * SIZE, y + LABEL_H))
            draw.text((col * SIZE + 3, y + 2), f"{ep.meta.task} f{frame}: {what}", fill="black")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(args.out)
    print(f"wrote {args.out} ({len(episodes)} episodes)")


if __name__ == "__main__":
    main()
