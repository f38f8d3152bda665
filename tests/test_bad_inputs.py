"""Bad input gets a clear message that names the problem and the fix, not a traceback (issue 10).

Each case is what a user types (the `lego-min` command line, in this process): the exit code is 2 and the
message, printed on stderr, names the file or option and what to do. Nothing here needs the simulator.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lego_min.cli import main
from helpers import make_tiny_checkpoint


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
    (tmp / "garbage.pth").write_bytes(bytes(range(256)) * 8)  # not a torch file at all
    shutil.copytree(checkpoint, tmp / "cut_ckpt")
    (tmp / "cut_ckpt" / "model.safetensors").write_bytes(weights[: len(weights) // 2])
    # a DetPool policy whose config.json was edited to read CLS features (issue 40 §4)
    shutil.copytree(checkpoint, tmp / "edited_ckpt")
    cache = tmp / "edited_demos" / "features" / "detpool-0123456789abcdef"
    cache.mkdir(parents=True)
    (cache / "meta.json").write_text(json.dumps({"spec": {"pooling": "detpool"}}))
    config = json.loads((tmp / "edited_ckpt" / "config.json").read_text())
    config["features"] |= {"cache": str(cache), "pooling": "cls"}
    (tmp / "edited_ckpt" / "config.json").write_text(json.dumps(config))
    from helpers import write_demo_folder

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
                                                  "lego-min pipeline: error: --reach-noise must be >= 0"),
        "a pretraining mask ratio of 1": (["pretrain", "--data", "synthetic", "--mask-ratio", "1.0", "--out", tmp / "m1"],
                                          "mask_ratio"),
        "a truncated --init weights file": (["pretrain", "--data", "synthetic", "--init", tmp / "cut.safetensors",
                                             "--out", tmp / "m2", "--steps", "1"], "cut.safetensors is not a checkpoint lego-min can read"),
        "a checkpoint with truncated weights": (["serve", "--checkpoint", tmp / "cut_ckpt"], "model.safetensors cannot be read"),
        "a checkpoint edited to read other features": (["serve", "--checkpoint", tmp / "edited_ckpt"],
                                                       "says pooling 'cls', but the policy was trained on the 'detpool'"),
        "an unknown camera": (["features", "--data", tmp / "demos", "--encoder", tmp / "encoder_for_features", "--cameras", "top"],
                              "--cameras: ['top'] not in episode"),
        "pretraining on a camera the demos lack": (["pretrain", "--data", tmp / "demos", "--cameras", "top", "--out", tmp / "m3",
                                                    "--steps", "1"], "has no camera 'top'"),
        "the checkpoint folder given as --features": (["train", "--features", checkpoint, "--out", tmp / "t4"],
                                                      "is not a feature cache"),
        "pretraining into an encoder folder": (["pretrain", "--data", "synthetic", "--out", tmp / "encoder", "--steps", "1"],
                                               "already holds an encoder"),
        # /sys refuses new folders even to root, so this is unwritable on every machine
        "an unwritable output folder": (["collect", "--out", "/sys/lego-min-test-out", "--toys", "2"],
                                        "/sys/lego-min-test-out: permission denied"),
        "toys written into an unwritable folder": (["toys", "--set", "2", "--out", "/sys/lego-min-test-toys"], "permission denied"),
        # checked by the library, printed by the CLI with its prefix (they used to exit 1 through SystemExit)
        "a toy set that is neither paper nor a number": (["toys", "--set", "many", "--out", tmp / "toys_bad"],
                                                         "lego-min toys: error: --set must be 'paper' or a positive number"),
        "a garbage --init .pth file": (["pretrain", "--data", "synthetic", "--init", tmp / "garbage.pth", "--out", tmp / "m4",
                                        "--steps", "1"], "garbage.pth is not a checkpoint lego-min can read"),
        "a pipeline override out of range": (["pipeline", "--profile", "quick", "--root", tmp / "run_bad", "--n-toys", "0"],
                                             "lego-min pipeline: error: --n-toys must be >= 1"),
    }


CASES = sorted(_cases(Path("/nonexistent"), Path("/nonexistent/a/b/c")))


@pytest.fixture(scope="module")
def bad_files(checkpoint, tmp_path_factory) -> Path:
    """The bad inputs, made once: the cases only read them, and each writes into an output folder of its own."""
    from lego_min.vision.mae import MaskedAutoencoder, PretrainConfig, save_checkpoint
    from lego_min.vision.vit import ViT

    tmp = tmp_path_factory.mktemp("bad_files")
    _prepare(tmp, checkpoint)
    for name in ("encoder", "encoder_for_features"):
        save_checkpoint(tmp / name, MaskedAutoencoder(ViT()), PretrainConfig(data="synthetic"), step=0)
    return tmp


def test_every_case_writes_into_an_output_folder_of_its_own():
    outs = [argv[argv.index("--out") + 1] for argv, _ in _cases(Path("/t"), Path("/c")).values() if "--out" in argv]
    assert len(outs) == len(set(map(str, outs)))  # the cases share their inputs, never an output


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_named(case, checkpoint, bad_files, capsys):
    tmp_path = bad_files
    argv, expected = _cases(tmp_path, checkpoint)[case]
    err = _run(argv, capsys)
    assert expected in err, err
    message = [line for line in err.strip().splitlines() if "it/s]" not in line]  # progress bars aside
    assert len(message) <= 2, err  # one message, not a page of a library's advice
    out = argv[argv.index("--out") + 1] if "--out" in argv else None
    if argv[0] in ("collect", "pretrain") and isinstance(out, Path) and tmp_path in out.parents \
            and case != "pretraining into an encoder folder":
        assert not out.exists(), f"the refused command left {sorted(out.rglob('*'))}"  # no empty stats/ or --out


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


def test_resume_messages_do_not_send_the_user_in_a_circle(tmp_path):
    """A run killed before its first save leaves an empty checkpoints/: without --resume training used to say
    'pass --resume', and with --resume 'train once without --resume'. Both now name the way out."""
    from helpers import tiny_train_config

    from lego_min.policy import synthetic_features, train

    source = synthetic_features(n_episodes=3, length=16, feature_dim=16)
    (tmp_path / "checkpoints").mkdir()
    with pytest.raises(FileExistsError, match="holds no finished checkpoint.*--overwrite"):
        train(tiny_train_config(tmp_path), source=source)
    with pytest.raises(FileNotFoundError, match="holds no finished checkpoint.*--overwrite"):
        train(tiny_train_config(tmp_path, resume=True), source=source)
    with pytest.raises(FileNotFoundError, match="no checkpoints yet; train once without --resume"):
        train(tiny_train_config(tmp_path / "never", resume=True), source=source)
    # a kill between writing a step and relinking `last`: --resume takes the newest finished step
    train(tiny_train_config(tmp_path, overwrite=True, steps=4, save_every=2), source=source)
    (tmp_path / "checkpoints" / "last").unlink()
    final = train(tiny_train_config(tmp_path, resume=True, steps=6), source=source)
    assert final.name == "000006"


def test_the_boundary_between_user_errors_and_bugs():
    """User errors print one line; a bug inside lego-min (a numpy broadcast error, a KeyError) keeps its
    traceback; a renderer that cannot start points at `lego-min doctor`."""
    import numpy as np

    from lego_min.cli import user_error_message
    from lego_min.errors import DatasetError, MissingNameError, UserError

    assert user_error_message(UserError("--lr must be positive")) == "--lr must be positive"
    assert user_error_message(MissingNameError("no camera 'top'")) == "no camera 'top'"  # no KeyError quotes
    assert "d.h5" in user_error_message(DatasetError("d.h5 is truncated"))
    try:
        open("/nonexistent/file.json")
    except FileNotFoundError as error:
        assert user_error_message(error) == "/nonexistent/file.json: no such file or folder"
    try:
        np.zeros(3) + np.zeros(4)
    except ValueError as error:
        assert user_error_message(error) is None
    assert user_error_message(KeyError("pose")) is None
    vulkan = RuntimeError("vk::Instance::enumeratePhysicalDevices: ErrorInitializationFailed")
    assert "lego-min doctor" in user_error_message(vulkan)
    assert user_error_message(RuntimeError("CUDA out of memory")) is None
    # a SAPIEN error about a mesh is not a Vulkan problem: it keeps its traceback instead of pointing at doctor
    assert user_error_message(RuntimeError("sapien: failed to load mesh /tmp/toy.obj")) is None
    assert "lego-min doctor" in user_error_message(RuntimeError("Failed to find a supported physical device"))


def test_a_bug_keeps_its_traceback(monkeypatch, capsys):
    import lego_min.toys.cli

    def broken(argv, prog):
        return {}["missing key"]

    monkeypatch.setattr(lego_min.toys.cli, "run", broken)
    with pytest.raises(KeyError):
        main(["toys"])


def test_an_internal_shape_bug_keeps_its_traceback_and_a_user_mistake_gets_one_line():
    """Broken invariants inside lego-min are ValueErrors with their traceback; bad input is a UserError."""
    import torch

    from lego_min.cli import user_error_message
    from lego_min.errors import UserError
    from lego_min.policy import LegoPolicy, policy_config_from_preset

    model = LegoPolicy(policy_config_from_preset("tiny", feature_dim=16, n_cams=2, history=4, chunk=3))
    with pytest.raises(ValueError, match="expected state") as shape_bug:
        model(torch.zeros(1, 4, 2, 16), torch.zeros(1, 4, 7))  # a state one number short: our bug, not the user's
    assert not isinstance(shape_bug.value, UserError) and user_error_message(shape_bug.value) is None
    with pytest.raises(UserError, match="unknown policy preset") as mistake:
        policy_config_from_preset("huge", feature_dim=16, n_cams=2)
    assert user_error_message(mistake.value) == str(mistake.value)


def test_a_truncated_training_state_is_named_with_the_way_out(tmp_path):
    from helpers import tiny_train_config

    from lego_min.errors import UserError
    from lego_min.policy import synthetic_features, train

    source = synthetic_features(n_episodes=3, length=16, feature_dim=16)
    last = train(tiny_train_config(tmp_path, steps=4), source=source)
    state = last / "training_state.pt"
    state.write_bytes(state.read_bytes()[:100])  # a copy cut short
    with pytest.raises(UserError, match="training_state.pt cannot be read.*--resume-from"):
        train(tiny_train_config(tmp_path, resume=True, steps=8), source=source)
