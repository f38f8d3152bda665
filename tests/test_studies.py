"""Chapter 6's study machinery at smoke scale: cells evaluate, write their JSON, skip when done, resume."""

from __future__ import annotations

import json
import os
from pathlib import Path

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


def test_committed_robustness_cells_count_as_done_for_the_paper_policy_on_any_clone(tmp_path):
    """The cells record the checkpoint relative to the repository and its weights, so a fresh clone resumes the
    study with the cells left instead of re-running the committed ones, and other weights in the same folder (a
    re-shipped policy) run them again."""
    import shutil

    from lego_min.paths import PAPER_POLICY, SHIPPED_POLICY
    from lego_min.studies import RESULTS, StudyConfig, _finished, checkpoint_label

    assert checkpoint_label(PAPER_POLICY) == "checkpoints/course-detpool-paper"
    cells = sorted((RESULTS / "robustness" / "cpu" / "cells").glob("*.json"))
    assert {c.stem for c in cells} >= {"baseline", "light40", "distractor3", "iou60"}
    config = StudyConfig(name="robustness", scale="cpu")
    assert config.checkpoint == PAPER_POLICY and all(_finished(c, config) for c in cells)
    assert not _finished(cells[0], StudyConfig(name="robustness", scale="cpu", checkpoint=SHIPPED_POLICY))  # another
    moved = tmp_path / "cell.json"  # the same folder name holding other weights
    recorded = json.loads(cells[0].read_text())
    moved.write_text(json.dumps({**recorded, "checkpoint": checkpoint_label(tmp_path / "policy")}))
    shutil.copytree(SHIPPED_POLICY, tmp_path / "policy")
    assert not _finished(moved, StudyConfig(name="robustness", scale="cpu", checkpoint=tmp_path / "policy"))


def _collection_records(n_toys: int, demos_per_toy: int, kinds=("cuboid", "sphere", "ring", "cylinder")):
    """Demo records and toys like a collection's index.json and toys.json: toy i has i % 5 + 1 primitives."""
    toys, records = {}, []
    for i in range(n_toys):
        toy_id = f"toy_{i:03d}"
        toys[toy_id] = {"toy_id": toy_id, "primitives": [{"kind": kinds[(i + j) % len(kinds)]} for j in range(i % 5 + 1)]}
        records += [{"episode_id": i * demos_per_toy + d, "toy_id": toy_id, "n_primitives": i % 5 + 1, "demo_index": d,
                     "length": 80} for d in range(demos_per_toy)]
    return records, toys


def test_training_cells_pick_nested_subsets_of_one_collection():
    from lego_min.studies.training import Cell, select_episodes

    records, toys = _collection_records(250, 2)
    full = select_episodes(records, toys, Cell("all"))
    assert len(full) == 500
    half = select_episodes(records, toys, Cell("d250", n_demos=250))  # every toy's first demo before any second one
    assert len(half) == 250 and {records[e]["demo_index"] for e in half} == {0}
    quarter = select_episodes(records, toys, Cell("d125", n_demos=125))
    assert set(quarter) < set(half)  # nested in the number of demos
    few = select_episodes(records, toys, Cell("t63-d125", n_toys=63, n_demos=125))
    more = select_episodes(records, toys, Cell("t125-d125", n_toys=125, n_demos=125))
    toys_of = lambda ids: {records[e]["toy_id"] for e in ids}  # noqa: E731
    assert len(toys_of(few)) == 63 and len(few) == 125 and toys_of(few) < toys_of(more)  # nested in the toys
    assert len(toys_of(more)) == 125 and {records[e]["demo_index"] for e in more} == {0}
    no_sphere = select_episodes(records, toys, Cell("no-sphere", n_demos=40, without="sphere"))
    assert len(no_sphere) == 40
    assert all(p["kind"] != "sphere" for e in no_sphere for p in toys[records[e]["toy_id"]]["primitives"])
    two = select_episodes(records, toys, Cell("only2", n_demos=50, n_primitives=2))
    assert {records[e]["n_primitives"] for e in two} == {2}


def test_a_training_cell_that_the_collection_cannot_fill_says_how_to_fix_it():
    from lego_min.errors import UserError
    from lego_min.studies.training import Cell, select_episodes

    records, toys = _collection_records(10, 2)
    with pytest.raises(UserError, match="--demos-per-toy"):
        select_episodes(records, toys, Cell("d100", n_toys=5, n_demos=100))
    with pytest.raises(UserError, match="--n-toys"):
        select_episodes(records, toys, Cell("t50", n_toys=50))
    with pytest.raises(UserError, match="not a primitive kind"):
        select_episodes(records, toys, Cell("bad", without="pyramid"))


@pytest.mark.parametrize("scale", ["cpu", "paper"])
def test_every_training_study_fits_the_collection_its_scale_names(scale):
    """cpu: the course collection (250 toys x 2 demos, topped up to 500); paper: 250 toys x 10 demos. Every cell
    of every study can be filled, and the reference (first) cell of a study is its paper-recipe setting."""
    from lego_min.studies.training import TRAINING_STUDIES, select_episodes, study_cells
    import lego_min.toys as toys_module

    per_toy = {"cpu": 2, "paper": 10}[scale]
    records, _ = _collection_records(250, per_toy)
    toys = {t.toy_id: {"toy_id": t.toy_id, "primitives": [{"kind": p.kind} for p in t.primitives]}
            for t in toys_module.toy_set(n=250)}
    ids = sorted(toys)
    records = [{**r, "toy_id": ids[int(r["toy_id"][4:])]} for r in records]  # the course's real toy mix
    for study in TRAINING_STUDIES:
        cells = study_cells(study, scale)
        assert len({c.name for c in cells}) == len(cells) >= 2
        for cell in cells:
            assert len(select_episodes(records, toys, cell)) == (cell.n_demos or len(records))
        assert (cells[0].history, cells[0].chunk, cells[0].action_mode) == (16, 16, "absolute")


def test_train_reads_a_list_of_episodes_and_rejects_a_bad_one(tmp_path):
    from lego_min.errors import UserError
    from lego_min.policy.train import listed_episodes

    (tmp_path / "ok.json").write_text("[3, 1]")
    assert listed_episodes([0, 1, 2, 3], tmp_path / "ok.json") == [1, 3]
    for text, match in (("[9]", "not training episodes"), ("{}", "non-empty JSON list"), ("[1,", "not JSON")):
        (tmp_path / "bad.json").write_text(text)
        with pytest.raises(UserError, match=match):
            listed_episodes([0, 1, 2, 3], tmp_path / "bad.json")
    with pytest.raises(UserError, match="no such file"):
        listed_episodes([0], tmp_path / "missing.json")


@pytest.mark.sim
@pytest.mark.slow
def test_a_training_study_at_smoke_scale_trains_evaluates_skips_and_summarises(tmp_path_factory, tmp_path):
    """The smoke run's collection (2 toys x 1 demo): each cell trains on its subset, is evaluated, and is skipped
    when run again; a cell the collection cannot fill is refused before anything trains."""
    import subprocess
    import sys

    from _smoke_run import run_smoke_pipeline, smoke_env
    from lego_min.paths import REPO_ROOT

    env = smoke_env(tmp_path_factory)
    assert run_smoke_pipeline(env).returncode == 0
    argv = [sys.executable, "-m", "lego_min.cli", "study", "toys-demos", "--scale", "smoke", "--out", str(tmp_path / "results"),
            "--work", str(tmp_path / "work")]
    done = subprocess.run(argv, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    cells = tmp_path / "results" / "toys-demos" / "smoke" / "cells"
    big, small = (json.loads((cells / f"{name}.json").read_text()) for name in ("tall-d2", "t1-d1"))
    assert (big["n_demos"], big["n_toys"], small["n_demos"], small["n_toys"]) == (2, 2, 1, 1)
    assert big["collection"] == "runs/smoke" and big["steps"] == 20 and big["ycb16"]["n_trials"] == 1
    assert json.loads((tmp_path / "work" / "policies" / "smoke" / small["policy_key"] / "episodes.json").read_text()) in ([0], [1])
    table = (cells.parent / "toys-demos.md").read_text()
    assert "| t1-d1 | 1 | 1 | 20 |" in table and (cells.parent / "toys-demos.png").exists()
    again = subprocess.run(argv, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and again.stdout.count("done already") == 2
    (cells / "t1-d1.json").write_text('{"cut by a kill')  # killed while writing: the policy is kept, the eval resumes
    resumed = subprocess.run(argv, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0 and "training LegoPolicy" not in resumed.stdout and "resuming" in resumed.stdout
    assert json.loads((cells / "t1-d1.json").read_text())["ycb16"] == small["ycb16"]
    short = subprocess.run([*argv[:4], "c-k", *argv[5:], "--cells", "c4-k4-d2"], cwd=REPO_ROOT, env=env,
                           capture_output=True, text=True, timeout=600)  # K = 4 < the 8 steps executed per chunk
    assert short.returncode == 0, short.stderr[-2000:]
    k4 = json.loads((tmp_path / "results" / "c-k" / "smoke" / "cells" / "c4-k4-d2.json").read_text())
    assert (k4["settings"]["history"], k4["settings"]["chunk"], k4["execute_steps"]) == (4, 4, 4)
    source_json = (Path(env["LEGO_DATA"]) / "runs" / "smoke" / "demos" / "trajectories.json").read_text()
    red = subprocess.run([*argv[:4], "colour", *argv[5:], "--cells", "red-d2"], cwd=REPO_ROOT, env=env,
                         capture_output=True, text=True, timeout=600)  # the same demos, rendered again in red
    assert red.returncode == 0, red.stderr[-2000:]
    recoloured = Path(env["LEGO_DATA"]) / "runs" / "smoke-red"
    episodes = json.loads((recoloured / "demos" / "trajectories.json").read_text())["episodes"]
    assert {e["env_kwargs"]["obj"]["toy"]["color"] for e in episodes} == {"red"}
    assert (recoloured / "demos" / "observations_64.h5").exists()
    assert (Path(env["LEGO_DATA"]) / "runs" / "smoke" / "demos" / "trajectories.json").read_text() == source_json
    red_cell = json.loads((tmp_path / "results" / "colour" / "smoke" / "cells" / "red-d2.json").read_text())
    assert red_cell["settings"]["color"] == "red" and red_cell["collection"] == "runs/smoke"
    assert red_cell["policy_key"] != big["policy_key"] and red_cell["ycb16"]["n_trials"] == 1
    bad = subprocess.run([*argv[:4], "primitives", *argv[5:], "--cells", "nope"], cwd=REPO_ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown cell" in bad.stderr


def test_cells_that_train_the_same_policy_share_it_across_studies():
    from lego_min.studies.training import policy_key, select_episodes, study_cells

    records, toys = _collection_records(250, 2)

    class Course:
        label, demos_digest = "runs/course", "0123456789ab"

        def cache(self, pooling):
            return Path(f"runs/course/demos/features/{pooling}-59906259ea5d8337")

    def key(study, name, collection=Course()):
        cell = next(c for c in study_cells(study, "cpu") if c.name == name)
        return policy_key(cell, select_episodes(records, toys, cell), collection, "cpu")

    reference = key("toys-demos", "tall-d500")
    assert reference == key("policy-size", "mini-d500") == key("c-k", "c16-k16-d500") == key("control", "absolute-d500")
    assert len({reference, key("control", "delta-d500"), key("c-k", "c4-k16-d500"), key("toys-demos", "tall-d250")}) == 4

    class Rebuilt(Course):  # the same folder collected again: other demos, another encoder
        demos_digest = "ba9876543210"

    assert key("c-k", "c16-k16-d500", Rebuilt()) != reference


def test_a_colour_cell_recolours_every_toy_and_the_other_cells_record_what_they_did_before():
    from lego_min.studies.recolour import recoloured_trajectories
    from lego_min.studies.training import Cell

    toy = {"toy_id": "toy_000", "color": "blue", "primitives": []}
    trajectories = {"episodes": [{"env_kwargs": {"obj": {"source": "toy", "toy": toy}}},
                                 {"env_kwargs": {"obj": {"source": "ycb", "toy": None}}}]}
    red = recoloured_trajectories(trajectories, "red")
    assert red["episodes"][0]["env_kwargs"]["obj"]["toy"]["color"] == "red" and toy["color"] == "blue"
    assert red["episodes"][1]["env_kwargs"]["obj"] == {"source": "ycb", "toy": None}
    assert "color" not in Cell("any").settings()  # committed cells of the other studies still count as done
    assert Cell("red", color="red").settings()["color"] == "red"


def test_a_training_study_whose_cells_are_all_committed_rewrites_its_table_without_the_collection(
        tmp_path, monkeypatch, capsys):
    """A fresh clone has the committed cells but not the course collection (28 min to rebuild): the study only
    summarises; a cell still to run asks for the collection."""
    import shutil

    from lego_min.cli import main
    from lego_min.paths import REPO_ROOT

    monkeypatch.setenv("LEGO_DATA", str(tmp_path / "data"))  # no runs/course here
    shutil.copytree(REPO_ROOT / "results" / "studies" / "control" / "cpu" / "cells", tmp_path / "out" / "control" / "cpu" / "cells")
    assert main(["study", "control", "--scale", "cpu", "--out", str(tmp_path / "out")]) == 0
    assert capsys.readouterr().out.count("done already") == 2
    table = (tmp_path / "out" / "control" / "cpu" / "control.md").read_text()
    assert "| absolute-d500 |" in table and "| delta-d500 |" in table
    (tmp_path / "out" / "control" / "cpu" / "cells" / "delta-d500.json").unlink()
    assert main(["study", "control", "--scale", "cpu", "--out", str(tmp_path / "out")]) == 2
    assert "not a pipeline run past its features step" in capsys.readouterr().err


def test_a_study_lists_its_cells_for_one_cluster_job_each(capsys):
    from lego_min.cli import main

    assert main(["study", "c-k", "--scale", "paper", "--list-cells"]) == 0
    assert capsys.readouterr().out.split() == ["c16-k16-d2500", "c16-k8-d2500", "c16-k4-d2500", "c8-k16-d2500", "c4-k16-d2500"]
    assert main(["study", "robustness", "--list-cells"]) == 0
    assert "light40" in capsys.readouterr().out.split()


@pytest.mark.sim
@pytest.mark.slow
def test_the_hint_of_a_study_without_a_collection_names_its_scale_and_folder_and_works(tmp_path, capsys, monkeypatch):
    """Issue 40 §3: the hint named the course profile (hours) without --root, even at --scale smoke."""
    import shlex
    import subprocess
    import sys

    from lego_min.cli import main
    from lego_min.paths import REPO_ROOT
    from lego_min.studies.training import Collection

    monkeypatch.setenv("LEGO_DATA", str(tmp_path / "data"))
    assert main(["study", "toys-demos", "--scale", "smoke", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    root = tmp_path / "data" / "runs" / "smoke"
    assert f"--profile smoke --root {root}" in err, err
    hinted = shlex.split(err.split("`")[1])
    assert hinted[0] == "lego-min"
    env = {**os.environ, "LEGO_DATA": str(tmp_path / "data"), "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-m", "lego_min.cli", *hinted[1:]], cwd=REPO_ROOT, env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    Collection(root)  # the study's collection now exists
