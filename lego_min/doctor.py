"""`lego-min doctor`: check that this machine can run the course, and say how to fix what it cannot."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from importlib import metadata

import tyro

from lego_min.paths import REPO_ROOT, ycb_dir

SETUP_HINT = "run `make install` from the repository root (it creates .venv and installs the pinned stack)"

# Rendering runs in a child process: a broken Vulkan driver can abort the interpreter, not just raise.
_RENDER_PROBE = r"""
import numpy as np
from lego_min.rendering import configure_vulkan
configure_vulkan()
import sapien
scene = sapien.Scene()
scene.set_ambient_light([0.6, 0.6, 0.6])
scene.add_directional_light([0, 1, -1], [1, 1, 1])
builder = scene.create_actor_builder()
builder.add_box_visual(half_size=[0.1, 0.1, 0.1], material=[0.9, 0.1, 0.1, 1])
builder.build_static(name="box")
camera = scene.add_camera("probe", 64, 64, 1.0, 0.01, 10.0)
camera.set_entity_pose(sapien.Pose([-0.6, 0, 0]))
scene.update_render()
camera.take_picture()
rgb = camera.get_picture("Color")[..., :3]
red = (rgb[..., 0] > 0.5) & (rgb[..., 1] < 0.3)
print(f"{rgb.shape[1]}x{rgb.shape[0]} frame, {int(red.sum())} red pixels, device: {sapien.render.get_device_summary().splitlines()[0] if hasattr(sapien.render, 'get_device_summary') else 'ok'}")
assert red.sum() > 100, "the frame is empty"
"""


@dataclass
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def check_python() -> Check:
    ok = sys.version_info >= (3, 11)
    return Check("python", ok, sys.version.split()[0], "" if ok else "install Python 3.11 or newer")


def check_torch() -> Check:
    try:
        import torch
    except ImportError as error:
        return Check("torch", False, str(error), SETUP_HINT + " (it installs the CPU wheel torch==2.13.0)")
    device = "cuda" if torch.cuda.is_available() else "cpu"
    return Check("torch", True, f"{torch.__version__} ({device}, {torch.get_num_threads()} threads)")


def check_numpy() -> Check:
    import numpy

    major = int(numpy.__version__.split(".")[0])
    ok = major < 2
    fix = "" if ok else "pip install 'numpy<2' 'opencv-python<4.12' 'opencv-python-headless<4.12' (mplib 0.1.1 segfaults under numpy 2)"
    return Check("numpy<2", ok, numpy.__version__, fix)


def check_maniskill() -> Check:
    versions = {name: _version(name) for name in ("mani-skill", "sapien", "mplib")}
    missing = [name for name, version in versions.items() if version is None]
    if missing:
        return Check("mani-skill", False, f"missing: {', '.join(missing)}", SETUP_HINT)
    detail = ", ".join(f"{name} {version}" for name, version in versions.items())
    ok = versions["mani-skill"] == "3.0.1"
    return Check("mani-skill", ok, detail, "" if ok else "pip install mani-skill==3.0.1 (the version this kit is built on)")


def check_rendering(timeout: float = 120.0) -> Check:
    try:
        done = subprocess.run([sys.executable, "-c", _RENDER_PROBE], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return Check("rendering", False, f"no frame within {timeout:.0f} s", "see `vulkaninfo --summary`")
    if done.returncode == 0:
        return Check("rendering", True, done.stdout.strip().splitlines()[-1])
    last = (done.stderr.strip() or done.stdout.strip() or f"exit {done.returncode}").splitlines()[-1]
    fix = (
        "SAPIEN needs a Vulkan device; on a CPU-only machine that is Mesa lavapipe >= 24.3. "
        "As root, run `bash scripts/setup_system.sh` (Debian 12: Mesa from bookworm-backports; Debian 13: main), "
        "then set VK_ICD_FILENAMES=/usr/share/vulkan/icd.d/lvp_icd.json if another driver is picked."
    )
    return Check("rendering", False, last[:300], fix)


def check_ycb() -> Check:
    root = ycb_dir()
    manifest = root / "manifest.json"
    fix = f"put the ycb16 folder (with manifest.json) at {root}, or point LEGO_YCB at it"
    if not manifest.exists():
        return Check("ycb16 assets", False, f"no manifest.json in {root}", fix)
    objects = json.loads(manifest.read_text())["objects"]
    missing = [
        f"{o['id']}/{o[key]}" for o in objects for key in ("collision", "visual") if o.get(key) and not (root / o["id"] / o[key]).exists()
    ]
    if missing:
        return Check("ycb16 assets", False, f"missing files: {', '.join(missing[:5])}", fix)
    return Check("ycb16 assets", True, f"{len(objects)} objects in {root}")


@dataclass
class DoctorConfig:
    """Check Python, torch, numpy<2, ManiSkill, CPU rendering and the YCB assets."""

    skip_render: bool = False


def run(argv: list[str], prog: str) -> int:
    config = tyro.cli(DoctorConfig, args=argv, prog=prog)
    checks = [check_python(), check_torch(), check_numpy(), check_maniskill(), check_ycb()]
    if not config.skip_render:
        checks.append(check_rendering())
    for check in checks:
        print(f"[{'ok' if check.ok else 'FAIL':>4}] {check.name:<13} {check.detail}")
        if not check.ok:
            print(f"       fix: {check.fix}")
    failed = [c.name for c in checks if not c.ok]
    print(f"\n{'all checks passed' if not failed else 'failed: ' + ', '.join(failed)} (repo: {REPO_ROOT})")
    return 1 if failed else 0
