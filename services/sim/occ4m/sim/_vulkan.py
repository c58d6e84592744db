"""Make SAPIEN find a Vulkan device on a CPU-only machine (Mesa lavapipe), before sapien is imported.

ManiSkill3 needs Mesa >= 24.3 lavapipe (scripts/setup_system.d/20-vulkan.sh installs it from
bookworm-backports). With several ICDs installed, the loader may try hardware drivers first; pointing
``VK_ICD_FILENAMES`` at the lavapipe ICD makes the choice explicit. A value already set wins.
"""

from __future__ import annotations

import glob
import os

_ICD_GLOBS = (
    "/usr/share/vulkan/icd.d/lvp_icd*.json",
    "/etc/vulkan/icd.d/lvp_icd*.json",
    "/usr/local/share/vulkan/icd.d/lvp_icd*.json",
)


def lavapipe_icd() -> str | None:
    """Path of the lavapipe ICD JSON, or None when none is installed."""
    for pattern in _ICD_GLOBS:
        found = sorted(glob.glob(pattern))
        if found:
            return found[0]
    return None


def ensure_vulkan() -> None:
    """Select lavapipe unless the caller chose an ICD or a GPU is present."""
    if "VK_ICD_FILENAMES" in os.environ or "VK_DRIVER_FILES" in os.environ:
        return
    if os.path.exists("/dev/nvidia0"):
        return
    icd = lavapipe_icd()
    if icd is not None:
        os.environ["VK_ICD_FILENAMES"] = icd
