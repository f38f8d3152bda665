"""Issue 40 §5: Ctrl-C and SIGTERM end a command with one line and the shell's exit status (130, 143), and what
was finished is kept: training saves the step it was in and `--resume` continues it bit-exactly."""

from __future__ import annotations

import csv
import os
import signal

import numpy as np
import pytest
import torch

from helpers import interrupt_deploy_waiting_for_a_server, tiny_train_config


def _losses(out) -> list[float]:
    with open(out / "log.csv") as f:
        return [float(row["loss"]) for row in csv.DictReader(f)]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_training_saves_the_step_and_resume_is_bit_exact(tmp_path, monkeypatch, signum):
    from lego_min.interrupts import Interrupted
    from lego_min.policy import synthetic_features, train
    import importlib

    train_module = importlib.import_module("lego_min.policy.train")

    torch.set_num_threads(1)
    source = synthetic_features(n_episodes=3, length=16, feature_dim=16)
    train(tiny_train_config(tmp_path / "full"), source=source)
    handlers = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))

    real_batch_indices, calls = train_module.batch_indices, []

    def batch_indices(*args, **kwargs):  # the signal arrives in the middle of step 7's computation
        calls.append(1)
        if len(calls) == 7:
            os.kill(os.getpid(), signum)
        return real_batch_indices(*args, **kwargs)

    monkeypatch.setattr(train_module, "batch_indices", batch_indices)
    with pytest.raises(Interrupted, match="stopped at step 7 of 30.*--resume continues it") as stopped:
        train(tiny_train_config(tmp_path / "stopped"), source=source)
    assert stopped.value.exit_status == 128 + signum
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == handlers  # handlers restored
    assert (tmp_path / "stopped" / "checkpoints" / "last").resolve().name == "000007"
    monkeypatch.setattr(train_module, "batch_indices", real_batch_indices)
    train(tiny_train_config(tmp_path / "stopped", resume=True), source=source)
    np.testing.assert_allclose(_losses(tmp_path / "stopped"), _losses(tmp_path / "full"), rtol=1e-6)


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_while_deploy_waits_for_its_server_ends_in_one_line(tmp_path, signum, status):
    """The case of the issue: deploy waiting for a server ended in a 12-frame traceback."""
    status_seen, err = interrupt_deploy_waiting_for_a_server(signum, tmp_path / "deploy")
    assert status_seen == status, err
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("lego-min deploy: interrupted") and "run the same command again" in lines[0]
    assert not (tmp_path / "deploy").exists()  # it had not started: nothing written


@pytest.mark.sim
@pytest.mark.slow
def test_ctrl_c_during_eval_keeps_the_finished_trials_and_the_rerun_resumes(tmp_path):
    """The case of the issue: Ctrl-C during `eval` ended in a 20-frame traceback."""
    import subprocess
    import sys
    import time

    from helpers import make_tiny_checkpoint, signal_until_it_ends

    checkpoint = make_tiny_checkpoint(tmp_path / "policy")
    out = tmp_path / "eval"
    command = [sys.executable, "-m", "lego_min.cli", "eval", "--checkpoint", str(checkpoint), "--objects",
               "056_tennis_ball", "--episodes-per-object", "4", "--max-steps", "40", "--record-per-object", "0",
               "--out", str(out)]
    # as from a terminal: a background job of a non-interactive shell (CI's) inherits an ignored SIGINT
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    episodes = out / "episodes.jsonl"
    deadline = time.monotonic() + 240
    while not (episodes.exists() and episodes.read_text().count("\n") >= 1) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert process.poll() is None, "the evaluation ended before it could be interrupted"
    status, err = signal_until_it_ends(process, signal.SIGINT)
    assert status == 130, err
    lines = [line for line in err.strip().splitlines() if line.strip() and "WARNING" not in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("lego-min eval: interrupted (Ctrl-C)") and "run the same command again" in lines[0]
    finished = [line for line in episodes.read_text().splitlines() if line.endswith("}")]
    assert 1 <= len(finished) < 4
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert f"resuming {out}: {len(finished)} of 4 episodes already done" in rerun.stdout
    assert episodes.read_text().splitlines()[: len(finished)] == finished  # kept as they were
