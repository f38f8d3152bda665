"""Every command-line case of tests/test_bad_inputs.py, run as a user types it, and what lego-min prints.

    .venv/bin/python scripts/bad_inputs_report.py > results/bad_inputs.md
"""

from __future__ import annotations

import contextlib
import io
import sys
import tempfile
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests"


def main() -> None:
    sys.path.insert(0, str(TESTS))
    import test_bad_inputs as cases
    from test_evaluate import make_tiny_checkpoint

    from lego_min.cli import main as lego_min

    root = Path(tempfile.mkdtemp())
    (root / "checkpoint").mkdir()
    checkpoint = make_tiny_checkpoint(root / "checkpoint")
    rows = []
    for case in cases.CASES:
        tmp = Path(tempfile.mkdtemp())
        cases._prepare(tmp, checkpoint)
        if case in ("pretraining into an encoder folder", "an unknown camera"):  # as the test does
            from lego_min.vision.mae import MaskedAutoencoder, PretrainConfig, save_checkpoint
            from lego_min.vision.vit import ViT

            for name in ("encoder", "encoder_for_features"):
                save_checkpoint(tmp / name, MaskedAutoencoder(ViT()), PretrainConfig(data="synthetic"), step=0)
        argv, _ = cases._cases(tmp, checkpoint)[case]
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = lego_min([str(a) for a in argv])
            except SystemExit as exit_:  # argument parsing: tyro / argparse exit with a message or a code
                code = exit_.code if isinstance(exit_.code, int) else 2
                if not isinstance(exit_.code, int):
                    err.write(str(exit_.code))
        lines = err.getvalue().strip().splitlines()
        lines = [m for m in lines if "error" in m.lower() or m.startswith("lego-min")] or lines[-1:]

        def hide(text) -> str:
            return str(text).replace(str(checkpoint), "<checkpoint>").replace(str(tmp), "<tmp>")

        message = hide(lines[-1] if lines else "").replace("|", "\\|")
        rows.append(f"| {case} | `lego-min {' '.join(hide(a) for a in argv)}` | {code} | {message[:300]} |")
    print("# Bad inputs and what lego-min prints\n")
    print("Made by `.venv/bin/python scripts/bad_inputs_report.py > results/bad_inputs.md` (issue 10).\n")
    print("| input | command | exit | what it prints (stderr, last line) |\n|---|---|---:|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
