"""Bad input gets a clear message that names the problem and the fix, not a traceback (issue 10).

Each case is what a user types (the `lego-min` command line, in this process): the exit code is 2 and the
message, printed on stderr, names the file or option and what to do. Nothing here needs the simulator.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lego_min.cli import main
from test_evaluate import make_tiny_checkpoint


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    return make_tiny_checkpoint(root)


def _run(argv, capsys) -> str:
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, f"exit {code}, stderr: {err}"
    assert "Traceback" not in err
    return err


def _prepare(tmp: Path, checkpoint: Path) -> None:
    """The bad files the cases point at."""
    import shutil

    shutil.copytree(checkpoint, tmp / "train_out" / "checkpoints" / "last")  # what `lego-min train --out train_out` leaves
    (tmp / "bad.json").write_text('[{"toy_id": "x"')
    (tmp / "empty.json").write_text("[]")
    (tmp / "dict.json").write_text('{"toys": []}')
    (tmp / "broken_ckpt").mkdir()
    (tmp / "broken_ckpt" / "config.json").write_text("{not json")
    (tmp / "smoke_root").mkdir()
    (tmp / "smoke_root" / "profile.json").write_text(json.dumps({"name": "smoke"}))
    weights = (checkpoint / "model.safetensors").read_bytes()
    (tmp / "cut.safetensors").write_bytes(weights[:1000])  # a copy cut short
    shutil.copytree(checkpoint, tmp / "cut_ckpt")
    (tmp / "cut_ckpt" / "model.safetensors").write_bytes(weights[: len(weights) // 2])
    from test_vision import write_demo_folder

    write_demo_folder(tmp / "demos")


def _cases(tmp: Path, checkpoint: Path) -> dict:
    train_out = tmp / "train_out"
    broken = tmp / "broken_ckpt"
    return {
        "a toys file that is not JSON": (["collect", "--out", tmp / "c1", "--toys", tmp / "bad.json"], "bad.json is not valid JSON"),
        "an empty toy list": (["collect", "--out", tmp / "c2", "--toys", tmp / "empty.json"], "holds no toys"),
        "a toys file that is not a list": (["collect", "--out", tmp / "c3", "--toys", tmp / "dict.json"], "must hold a JSON list"),
        "a missing toys file": (["collect", "--out", tmp / "c4", "--toys", tmp / "nope.json"], "not 'paper', 'val', a number"),
        "too many paper toys": (["collect", "--out", tmp / "c5", "--toys", "999"], "choose 1..250 toys"),
        "a bad shard": (["collect", "--out", tmp / "c6", "--toys", "2", "--shard", "3/2"], "shard"),
        "zero workers": (["collect", "--out", tmp / "c7", "--toys", "2", "--workers", "0"], "--workers"),
        "a train output folder as the checkpoint": (["eval", "--checkpoint", train_out, "--objects", "011_banana"],
                                                     "is a training output folder; pass its checkpoint"),
        "a folder that is no checkpoint": (["eval", "--checkpoint", tmp, "--objects", "011_banana"], "not a policy checkpoint"),
        "an unknown object": (["eval", "--checkpoint", checkpoint, "--objects", "012_pineapple", "--out", tmp / "e1"],
                              "unknown object '012_pineapple'"),
        "zero episodes": (["eval", "--checkpoint", checkpoint, "--episodes-per-object", "0", "--out", tmp / "e2"],
                          "episodes_per_object"),
        "a policy checkpoint given as the encoder": (["eval", "--checkpoint", checkpoint, "--encoder-checkpoint", checkpoint,
                                                      "--objects", "011_banana", "--out", tmp / "e3"],
                                                     "is a policy checkpoint (from `lego-min train`), not an encoder"),
        "a damaged config.json": (["eval", "--checkpoint", broken, "--objects", "011_banana", "--out", tmp / "e4"],
                                  "config.json is not valid JSON"),
        "a negative learning rate": (["train", "--features", tmp, "--lr", "-1", "--out", tmp / "t1"], "--lr must be positive"),
        "no features for training": (["train", "--out", tmp / "t2"], "no training data"),
        "a serve checkpoint that is a folder of nothing": (["serve", "--checkpoint", tmp], "no config.json there"),
        "serve with an unknown segmenter": (["serve", "--checkpoint", checkpoint, "--segmenter", "sam"], "--segmenter 'sam'"),
        "deploy to a DROID robot without camera ids": (["deploy", "--robot", "droid", "--server", "ws://127.0.0.1:1",
                                                        "--out", tmp / "d1"], "--robot droid needs --droid-cameras"),
        "deploy with an unknown mask source": (["deploy", "--masks", "magic", "--out", tmp / "d2"], "--masks 'magic'"),
        "deploy with zero steps": (["deploy", "--max-steps", "0", "--out", tmp / "d3"], "--max-steps"),
        "deploy to a server address that is not a websocket": (["deploy", "--server", "http://x:8000", "--out", tmp / "d4"],
                                                               "expected a websocket address"),
        "a pipeline root holding another profile": (["pipeline", "--profile", "quick", "--root", tmp / "smoke_root"],
                                                    "holds a run of the 'smoke' profile"),
        "a pipeline with a negative DART noise": (["pipeline", "--profile", "quick", "--reach-noise", "-1", "--root", tmp / "p2"],
                                                  None),
        "a pretraining mask ratio of 1": (["pretrain", "--data", "synthetic", "--mask-ratio", "1.0", "--out", tmp / "m1"],
                                          "mask_ratio"),
        "a truncated --init weights file": (["pretrain", "--data", "synthetic", "--init", tmp / "cut.safetensors",
                                             "--out", tmp / "m2", "--steps", "1"], "cut.safetensors cannot be read as weights"),
        "a checkpoint with truncated weights": (["serve", "--checkpoint", tmp / "cut_ckpt"], "model.safetensors cannot be read"),
        "an unknown camera": (["features", "--data", tmp / "demos", "--encoder", tmp / "encoder_for_features", "--cameras", "top"],
                              "--cameras: ['top'] not in episode"),
        "pretraining on a camera the demos lack": (["pretrain", "--data", tmp / "demos", "--cameras", "top", "--out", tmp / "m3",
                                                    "--steps", "1"], "has no camera 'top'"),
        "the checkpoint folder given as --features": (["train", "--features", checkpoint, "--out", tmp / "t4"],
                                                      "is not a feature cache"),
        "pretraining into an encoder folder": (["pretrain", "--data", "synthetic", "--out", tmp / "encoder", "--steps", "1"],
                                               "already holds an encoder"),
    }


CASES = sorted(_cases(Path("/nonexistent"), Path("/nonexistent/a/b/c")))


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_named(case, checkpoint, tmp_path, capsys):
    _prepare(tmp_path, checkpoint)
    argv, expected = _cases(tmp_path, checkpoint)[case]
    if case in ("pretraining into an encoder folder", "an unknown camera"):
        from lego_min.vision.mae import MaskedAutoencoder, PretrainConfig, save_checkpoint
        from lego_min.vision.vit import ViT

        for name in ("encoder", "encoder_for_features"):
            save_checkpoint(tmp_path / name, MaskedAutoencoder(ViT()), PretrainConfig(data="synthetic"), step=0)
    if expected is None:  # validated by the option parser or with SystemExit: a message and a non-zero exit, no traceback
        with pytest.raises(SystemExit) as exit_info:
            main([str(a) for a in argv])
        assert exit_info.value.code not in (0, None)
        err = capsys.readouterr().err
        assert "Traceback" not in err
        return
    err = _run(argv, capsys)
    assert expected in err, err


def test_an_episode_missing_a_camera_is_refused_not_skipped(tmp_path):
    """Pretraining used to take fewer frames, silently, from an episode whose observation file lacked a camera."""
    import numpy as np

    from lego_min.vision.data import sample_frames

    class TwoEpisodes:
        records = [{"episode_id": 0}, {"episode_id": 1}]

        def load_episode(self, episode_id):
            cameras = ("left", "right") if episode_id == 0 else ("left",)
            return {"rgb": {c: np.zeros((2, 8, 8, 3), np.uint8) for c in cameras}}

    with pytest.raises(ValueError, match="episode 1 has no camera 'right'"):
        sample_frames(TwoEpisodes(), seed=1)
