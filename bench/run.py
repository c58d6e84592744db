"""`make bench`: run every benchmark script in this folder, one after another, and print its table."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    only = set(sys.argv[1:])
    status = 0
    for script in sorted(HERE.glob("*.py")):
        if script.name == "run.py" or (only and script.stem not in only):
            continue
        print(f"\n## {script.stem}\n", flush=True)
        status |= subprocess.call([sys.executable, str(script)])
    return status


if __name__ == "__main__":
    raise SystemExit(main())
