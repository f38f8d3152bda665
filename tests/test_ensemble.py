"""Policy ensembles: a checkpoint folder over several members whose chunks are averaged."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lego_min.errors import UserError
from lego_min.policy import PolicyRunner, synthetic_features, train
from lego_min.experiments.ensemble import EnsembleRunner, is_ensemble, write_ensemble
from lego_min.policy.runner import load_policy_runner
from helpers import tiny_train_config


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Three members trained alike from three seeds, shared by the module's tests (four trainings in all)."""
    root = tmp_path_factory.mktemp("members")
    source = synthetic_features(n_episodes=2, length=12, feature_dim=16)
    return source, [train(tiny_train_config(root / f"seed{k}", seed=k), source=source) for k in range(3)]


def test_ensemble_averages_its_members_chunks(tmp_path, trained):
    source, members = trained
    folder = write_ensemble(members, tmp_path / "ensemble")
    assert is_ensemble(folder) and not is_ensemble(members[0])
    with pytest.raises(UserError, match="no encoder checkpoint"):  # found through the first member, like a policy
        load_policy_runner(folder)
    runner = EnsembleRunner(folder, encoder=torch.nn.Identity())  # the synthetic features are given: no encoder
    assert len(runner.members) == 3 and all(m.encoder is runner.encoder for m in runner.members)
    singles = [PolicyRunner(m, encoder=torch.nn.Identity()) for m in members]
    episode = source.load_episode(source.episode_ids[0])
    for t in range(5):  # the members' histories advance together
        got = runner.act_features(episode["features"][t], episode["state"][t])
        expected = np.mean([s.act_features(episode["features"][t], episode["state"][t]) for s in singles], axis=0)
        np.testing.assert_allclose(got, expected, atol=1e-6)
    assert not np.allclose(*(s.act_features(episode["features"][5], episode["state"][5]) for s in singles[:2]))
    runner.reset()
    assert all(len(m._states) == 0 for m in runner.members)


def test_ensemble_refuses_members_that_read_other_inputs(tmp_path, trained):
    members = trained[1][:1]
    other = train(tiny_train_config(tmp_path / "other"), source=synthetic_features(n_episodes=2, length=12, feature_dim=8))
    with pytest.raises(UserError, match="feature_dim"):
        write_ensemble([members[0], other], tmp_path / "bad")
    with pytest.raises(UserError, match="at least two"):
        write_ensemble(members, tmp_path / "bad")
    with pytest.raises(FileExistsError, match="single policy"):
        write_ensemble([members[0], members[0]], members[0])
    folder = write_ensemble([members[0], members[0]], tmp_path / "gone")
    config = json.loads((folder / "config.json").read_text())
    config["members"][1] = str(tmp_path / "nowhere")
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        EnsembleRunner(folder, encoder=torch.nn.Identity())


def test_ensemble_command_writes_the_folder(tmp_path, capsys, trained):
    from lego_min.cli import main

    members = trained[1][:2]
    assert main(["ensemble", "--members", *map(str, members), "--out", str(tmp_path / "both")]) == 0
    assert "an ensemble of 2 policies" in capsys.readouterr().out and is_ensemble(tmp_path / "both")
    assert main(["ensemble", "--members", str(members[0]), "--out", str(tmp_path / "one")]) == 2
    assert "at least two" in capsys.readouterr().err
