"""Chapter 8 (7b) runs as a script: its hand cases, the scripted grasp at ManiSkill's drive torque and at the kit's,
and the committed hand results with the finger-force figure."""

from pathlib import Path

import pytest

from _chapter_run import run_chapter_script


@pytest.mark.sim
def test_chapter08_throws_at_maniskills_torque_lifts_at_the_kits_and_reads_the_hand_results(tmp_path):
    out = run_chapter_script("08_dexterous.py", tmp_path, timeout=300).stdout
    assert "a Panda-sized action is refused: inspire_left actions have 12 numbers, got 8" in out
    assert "index half closed: [1.  1.  1.  0.5 1.  1. ]" in out
    assert "500.0 N at a 4 cm fingertip" in out and "2.5 N at a 4 cm fingertip" in out
    thrown, held = (line for line in out.splitlines() if line.startswith("drives capped at"))
    assert "success False" in thrown and "success True" in held  # the real env: the cap decides the grasp
    assert "| tilted-pinch | 0.1 | 79/108 | 11 |" in out  # results/hand/finger-force.json
    assert "324 of 1592 attempts lifted (20 %)" in out  # results/hand/course-demos.json
    assert "| detpool | 8/48 | 2/64 (3.1 %) | 1-11 | 17 |" in out  # results/hand/course/
    assert (Path(tmp_path) / "ch08" / "finger_force.png").stat().st_size > 10_000
