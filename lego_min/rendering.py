"""Pointing SAPIEN at a Vulkan driver before it is imported.

On a CPU-only machine the only Vulkan device is Mesa's lavapipe (>= 24.3, see scripts/setup_system.sh).
The Vulkan loader would also try every other ICD it finds (intel, radeon, ...), which fail noisily on a
machine without that hardware, so when no NVIDIA driver is present we name lavapipe explicitly.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

LAVAPIPE_ICD = Path("/usr/share/vulkan/icd.d/lvp_icd.json")


def configure_vulkan() -> None:
    """Set VK_ICD_FILENAMES to lavapipe unless the user chose a driver or an NVIDIA GPU is present."""
    if "VK_ICD_FILENAMES" in os.environ or "VK_DRIVER_FILES" in os.environ:
        return
    if shutil.which("nvidia-smi"):
        return
    if LAVAPIPE_ICD.exists():
        os.environ["VK_ICD_FILENAMES"] = str(LAVAPIPE_ICD)
