"""Every bad input of tests/test_bad_inputs.py, run as a user types it, and what lego-min prints.

    .venv/bin/python scripts/bad_inputs_report.py > results/bad_inputs.md
"""
import contextlib, io, sys, tempfile
from pathlib import Path
sys.path.insert(0, "/work/main/tests")
import test_bad_inputs as t
from test_evaluate import make_tiny_checkpoint
from lego_min.cli import main
root = Path(tempfile.mkdtemp())
(root / "ck").mkdir(); ckpt = make_tiny_checkpoint(root / "ck")
rows = []
for case in t.CASES:
    tmp = Path(tempfile.mkdtemp())
    t._prepare(tmp, ckpt)
    if case in ("pretraining into an encoder folder", "an unknown camera"):
        from lego_min.vision.mae import MaskedAutoencoder, PretrainConfig, save_checkpoint
        from lego_min.vision.vit import ViT
        for name in ("encoder", "encoder_for_features"):
            save_checkpoint(tmp / name, MaskedAutoencoder(ViT()), PretrainConfig(data="synthetic"), step=0)
    argv, _ = t._cases(tmp, ckpt)[case]
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as e:  # argument parsing: tyro / argparse exit with a message or a code
            code = e.code if isinstance(e.code, int) else 2
            if not isinstance(e.code, int):
                err.write(str(e.code))
    msg = err.getvalue().strip().splitlines()
    msg = [m for m in msg if "error" in m.lower() or m.startswith("lego-min")] or msg[-1:]
    hide = lambda text: str(text).replace(str(ckpt), "<checkpoint>").replace(str(tmp), "<tmp>")  # noqa: E731
    line = hide(msg[-1] if msg else "").replace("|", "\\|")
    rows.append(f"| {case} | `lego-min {' '.join(hide(a) for a in argv)}` | {code} | {line[:300]} |")
print("# Bad inputs and what lego-min prints\n\nMade by `.venv/bin/python scripts/bad_inputs_report.py > results/bad_inputs.md` (issue 10).\n")
print("| input | command | exit | what it prints (stderr, last line) |\n|---|---|---:|---|")
print("\n".join(rows))
