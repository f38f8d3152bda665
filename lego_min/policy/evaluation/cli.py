"""`lego-min eval`: parse EvalConfig, evaluate, print the table."""

from __future__ import annotations

from pathlib import Path

from lego_min.policy.evaluation.artefacts import HIGHLIGHTS_FILE, INFO_FILE, TABLE_FILE, markdown_table
from lego_min.policy.evaluation.protocol import EvalConfig
from lego_min.policy.evaluation.run import default_out, evaluate


def run_eval_cli(argv: list[str], prog: str) -> int:
    """`lego-min eval`: parse EvalConfig, evaluate, print the table."""
    import tyro

    from lego_min.rendering import configure_vulkan

    configure_vulkan()
    cfg = tyro.cli(EvalConfig, args=argv, prog=prog)
    info = evaluate(cfg)
    out = Path(cfg.out) if cfg.out else default_out(cfg)
    print(markdown_table(info))
    print(f"wrote {out / INFO_FILE}, {out / TABLE_FILE}" + (f", {out / HIGHLIGHTS_FILE}" if info.get("highlights_video") else ""))
    return 0
