"""`lego-min package`: a policy and its frozen encoder in one folder that can be moved, committed and served."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from lego_min.cli import main
from helpers import make_tiny_checkpoint


def _probe(runner, steps=5):
    """The same observations for any runner: its action chunks, stacked."""
    rng = np.random.default_rng(1)
    runner.reset()
    chunks = []
    for _ in range(steps):
        rgb = {c: rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for c in runner.cameras}
        mask = {c: np.pad(np.ones((20, 20), bool), 22) for c in runner.cameras}
        state = np.array([0.0, 0.4, 0.0, -2.0, 0.0, 2.4, 0.8, 0.04], np.float32) + rng.normal(0, 0.02, 8).astype(np.float32)
        chunks.append(runner.act(rgb, mask, state))
    return np.stack(chunks)


def test_a_package_runs_anywhere_like_the_original(tmp_path, capsys):
    from lego_min.policy.runner import PolicyRunner

    checkpoint = make_tiny_checkpoint(tmp_path / "train")
    expected = _probe(PolicyRunner(checkpoint))
    assert main(["package", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "pkg")]) == 0
    assert "packaged" in capsys.readouterr().out
    moved = tmp_path / "elsewhere" / "course-detpool"
    moved.parent.mkdir()
    shutil.move(tmp_path / "pkg", moved)
    shutil.rmtree(tmp_path / "train")  # the training machine's encoder is gone: the package carries its own
    config = json.loads((moved / "config.json").read_text())
    assert config["features"]["encoder_checkpoint"] == "encoder" and config["packaged_from"]["encoder_dtype"] == "float16"
    assert sorted(p.name for p in moved.iterdir()) == ["config.json", "encoder", "model.safetensors", "normalization.json"]
    np.testing.assert_allclose(_probe(PolicyRunner(moved)), expected, atol=1e-3)


def test_package_refuses_what_it_cannot_carry_and_never_removes_a_stranger(tmp_path, capsys):
    checkpoint = make_tiny_checkpoint(tmp_path / "train")
    stranger = tmp_path / "mine"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("mine")
    assert main(["package", "--checkpoint", str(checkpoint), "--out", str(stranger), "--overwrite"]) == 2
    assert "not a package written by `lego-min package`" in capsys.readouterr().err
    assert (stranger / "notes.txt").read_text() == "mine"
    assert main(["package", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "pkg")]) == 0
    assert main(["package", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "pkg")]) == 2
    assert main(["package", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "pkg"), "--overwrite"]) == 0
    config = json.loads((checkpoint / "config.json").read_text())
    config["features"] = {"pooling": "oracle"}
    (checkpoint / "config.json").write_text(json.dumps(config))
    assert main(["package", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "oracle")]) == 2
    assert "only a policy trained on camera features" in capsys.readouterr().err
    assert not (tmp_path / "oracle").exists() and not (tmp_path / "oracle.partial").exists()


def test_an_encoder_that_float16_would_change_is_kept_in_float32(tmp_path, capsys):
    from lego_min.policy.runner import PolicyRunner

    checkpoint = make_tiny_checkpoint(tmp_path / "train")
    # no difference at all is tolerated: float16 rounding changes the actions, so the package falls back to float32
    assert main(["package", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "pkg"), "--tolerance-rad", "0"]) == 0
    config = json.loads((tmp_path / "pkg" / "config.json").read_text())
    assert config["packaged_from"]["encoder_dtype"] == "float32"
    assert config["packaged_from"]["largest_action_difference_rad"] == 0.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pkg", "train"]  # no staging folder left behind
    np.testing.assert_array_equal(_probe(PolicyRunner(tmp_path / "pkg")), _probe(PolicyRunner(checkpoint)))
