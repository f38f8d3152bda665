"""Chapter 6's study machinery at smoke scale: cells evaluate, write their JSON, skip when done, resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from lego_min.studies.similarity import chamfer, normalised_points, similarity_table


def test_chamfer_on_normalised_meshes_finds_the_same_shape_at_any_size_and_pose():
    box = trimesh.creation.box(extents=(0.1, 0.05, 0.03))
    turned = box.copy().apply_transform(trimesh.transformations.rotation_matrix(0.7, [0.3, 0.5, 1.0]))
    turned.apply_scale(2.5)
    toys = {"box": trimesh.creation.box(extents=(0.04, 0.02, 0.012)), "ball": trimesh.creation.icosphere(radius=0.03),
            "rod": trimesh.creation.cylinder(radius=0.005, height=0.2)}
    result = similarity_table({"cracker": turned, "orange": trimesh.creation.icosphere(radius=0.05)}, toys,
                              {"cracker": (3, 4), "orange": (1, 4)})
    closest = {r["object_id"]: r["closest_toy"] for r in result["objects"]}
    assert closest == {"cracker": "box", "orange": "ball"}
    assert max(r["chamfer"] for r in result["objects"]) < 0.1  # same shapes: near zero after normalisation
    a, b = normalised_points(toys["box"]), normalised_points(toys["rod"])
    assert chamfer(a, b) > 0.2 and chamfer(a, a) == 0.0
    assert set(result["buckets"]) <= {"easy", "medium", "hard"}  # two objects fill at most two of the three


@pytest.mark.sim
@pytest.mark.slow
def test_a_robustness_study_at_smoke_scale_writes_skips_and_resumes(tmp_path, capsys):
    from lego_min.cli import main
    from helpers import make_tiny_checkpoint

    checkpoint = make_tiny_checkpoint(tmp_path / "ckpt")
    argv = ["study", "robustness", "--scale", "smoke", "--cells", "baseline", "light40", "--checkpoint", str(checkpoint),
            "--out", str(tmp_path / "results"), "--work", str(tmp_path / "work")]
    assert main(argv) == 0
    cells = tmp_path / "results" / "robustness" / "smoke" / "cells"
    light = json.loads((cells / "light40.json").read_text())
    assert light["settings"] == {"lighting": 0.4} and light["ycb16"]["n_trials"] == 1 and light["paper_pc_success_250_demos"] == 55.0
    assert (cells.parent / "robustness.md").exists() and (cells.parent / "robustness.png").exists()
    capsys.readouterr()
    assert main(argv) == 0  # everything done: both cells skipped
    assert capsys.readouterr().out.count("done already") == 2
    (cells / "light40.json").write_text('{"cut by a kill')  # a cell killed while writing: run again, its eval resumes
    assert main(argv) == 0
    assert "resuming" in capsys.readouterr().out and json.loads((cells / "light40.json").read_text())["cell"] == "light40"
    assert main([*argv[:5], "nope", *argv[6:]]) == 2


def test_committed_robustness_cells_count_as_done_for_the_shipped_policy_on_any_clone():
    """The cells record the shipped checkpoint relative to the repository, so a fresh clone resumes the study
    with the cells left instead of re-running the committed ones."""
    from lego_min.paths import SHIPPED_POLICY
    from lego_min.studies import RESULTS, StudyConfig, _finished, checkpoint_label

    assert checkpoint_label(SHIPPED_POLICY) == "checkpoints/course-detpool"
    cells = sorted((RESULTS / "robustness" / "cpu" / "cells").glob("*.json"))
    assert {c.stem for c in cells} >= {"baseline", "light40", "distractor3", "iou60"}
    config = StudyConfig(name="robustness", scale="cpu")
    assert all(_finished(c, config) for c in cells)
    assert not _finished(cells[0], StudyConfig(name="robustness", scale="cpu", checkpoint=RESULTS))  # another policy
