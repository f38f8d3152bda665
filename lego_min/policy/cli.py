"""`lego-min train` (and `lego-min eval`, whose code lives in lego_min.policy.evaluation)."""

from __future__ import annotations

import tyro

from lego_min.policy.train import TrainConfig, train


def run_train(argv: list[str], prog: str) -> int:
    """lego-min train --features DIR --out DIR [--steps N --preset vit-b --action-mode delta --resume ...]"""
    config = tyro.cli(TrainConfig, args=argv, prog=prog)
    train(config)  # bad input raises UserError, which lego_min.cli.main prints in one line; a bug keeps its traceback
    return 0


def run_eval(argv: list[str], prog: str):
    # Imported lazily: evaluation pulls in the simulator, training must not.
    from lego_min.policy.evaluation.cli import run_eval_cli

    return run_eval_cli(argv, prog)
