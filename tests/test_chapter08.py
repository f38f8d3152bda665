"""Chapter 8 (7b) runs as a script: its hand cases, the scripted grasp with ManiSkill's hand and with the kit's body,
and the committed hand results with the finger-force figure."""

from pathlib import Path

import pytest

from _chapter_run import run_chapter_script


@pytest.mark.sim
def test_chapter08_throws_with_sapiens_tendons_lifts_with_the_kits_and_reads_the_hand_results(tmp_path):
    out = run_chapter_script("08_dexterous.py", tmp_path, timeout=300).stdout
    assert "a Panda-sized action is refused: inspire_left actions have 12 numbers, got 8" in out
    assert "index half closed: [1.  1.  1.  0.5 1.  1. ]" in out
    assert "500.0 N at a 4 cm fingertip" in out and "2.5 N at a 4 cm fingertip" in out
    grasps = {line.split(":")[0]: line for line in out.splitlines() if "the object ends at" in line}
    # the real env: SAPIEN's undamped tendons throw the cylinder away, the damped ones hold it, at either torque
    assert "success False" in grasps["ManiSkill's hand (20 N m, SAPIEN's tendons)"]
    assert "success True" in grasps["20 N m, damped tendons"] and "success True" in grasps["the kit's body (0.1 N m, damped tendons)"]
    assert "| tilted-pinch, SAPIEN's tendons | 0.1 | 79/108 | 11 |" in out  # results/hand/finger-force.json
    assert "| tilted-pinch, damped tendons | 20 | 108/108 | 0 |" in out  # results/hand/tilted-pinch-damped-tendons-20.json
    assert "| 4 cm down | 6/48, 12 | 15/48, 0 |" in out  # results/hand/divergence*.json
    assert "| SAPIEN's | 324/1592 (20 %) | 101 of 250 |" in out  # results/hand/course-demos-sapien-tendons.json
    assert "| damped | 299/1662 (18 %) | 95 of 250 |" in out  # results/hand/course-demos.json
    assert "0.1: 39/80, 0.25: 39/80, 0.5: 39/80, 20: 39/80" in out  # results/hand/tilted-pinch-toys-*.json
    assert "| SAPIEN's | detpool | 8/48 | 2/64 (3.1 %) | 1-11 | 17 |" in out  # results/hand/course-sapien-tendons/
    assert "| damped | detpool | 14/48 | 13/64 (20.3 %) | 12-32 | 0 |" in out  # results/hand/course/
    assert "| damped, full grid | detpool | 8/48 | 55/256 (21.5 %) | 17-27 | 0 |" in out  # results/hand/course-grid/
    assert "| damped, full grid | mean | 7/48 | 37/256 (14.5 %) | 11-19 | 0 |" in out
    # the demonstrator (results/hand/scripted-*.json) beside the policy on the very same trials
    assert "| validation toys | detpool | 48 | 21 | 8 | 8 | 0 |" in out
    assert "| ycb16 | detpool | 256 | 82 | 55 | 40 | 15 |" in out
    assert "| 011_banana | 0/16 | 9/16 |" in out
    assert (Path(tmp_path) / "ch08" / "finger_force.png").stat().st_size > 10_000
