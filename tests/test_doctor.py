"""`lego-min doctor` reports each check, and a failure comes with its fix."""

from __future__ import annotations

import pytest

from lego_min import doctor


@pytest.mark.sim
def test_doctor_renders_a_frame_on_this_machine():
    check = doctor.check_rendering()
    assert check.ok, f"{check.detail}\nfix: {check.fix}"
    assert "64x64 frame" in check.detail


@pytest.mark.sim
def test_rendering_failure_names_the_fix(monkeypatch):
    monkeypatch.setenv("VK_ICD_FILENAMES", "/nonexistent/icd.json")
    check = doctor.check_rendering()
    assert not check.ok
    assert "lavapipe" in check.fix and "setup_system.sh" in check.fix


def test_missing_ycb_assets_say_where_to_put_them(monkeypatch, tmp_path):
    monkeypatch.setenv("LEGO_YCB", str(tmp_path / "nowhere"))
    check = doctor.check_ycb()
    assert not check.ok
    assert "LEGO_YCB" in check.fix and "nowhere" in check.fix


def test_doctor_command_passes_here(capsys):
    assert doctor.run(["--skip-render"], prog="lego-min doctor") == 0
    assert "all checks passed" in capsys.readouterr().out
