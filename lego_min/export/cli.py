"""`lego-min export lerobot --demos DIR --out DIR`: the demos in another project's dataset format."""

from __future__ import annotations

import json

FORMATS = ("lerobot",)


def run(argv: list[str], prog: str) -> int:
    import tyro

    from lego_min.errors import UserError
    from lego_min.export.lerobot import LeRobotExportConfig, export_lerobot

    if not argv or argv[0] in ("-h", "--help"):
        print(f"usage: {prog} {{{','.join(FORMATS)}}} [options]\n\n  lerobot  a LeRobot v3.0 dataset "
              f"(meta/info.json, parquet data, mp4 videos, stats); `{prog} lerobot --help` for its options")
        if not argv:
            return 2  # a format is required
        raise SystemExit(0)  # like every other command's --help
    if argv[0] not in FORMATS:
        raise UserError(f"unknown export format {argv[0]!r}; choose one of {FORMATS} (e.g. `{prog} lerobot --demos DIR --out DIR`)")
    config = tyro.cli(LeRobotExportConfig, args=argv[1:], prog=f"{prog} lerobot")
    out = export_lerobot(config)
    totals = json.loads((out / "meta" / "info.json").read_text())
    print(f"wrote {out}: {totals['total_episodes']} episodes, {totals['total_frames']} frames (LeRobot {totals['codebase_version']})")
    return 0
