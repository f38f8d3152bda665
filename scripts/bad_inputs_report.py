"""Every command-line case of tests/test_bad_inputs.py, run as a user types it, and what lego-min prints.

    .venv/bin/python scripts/bad_inputs_report.py > results/bad_inputs.md
"""

from __future__ import annotations

import contextlib
import io
import json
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
    print("Made by `.venv/bin/python scripts/bad_inputs_report.py > results/bad_inputs.md` (issues 10 and 40).\n")
    print("| input | command | exit | what it prints (stderr, last line) |\n|---|---|---:|---|")
    print("\n".join(rows))
    print("\n## Faults beyond one command line (issue 40)\n")
    print("Each is run here as described; the test named beside it pins the behaviour.\n")
    print("| fault | what happens | exit | what it prints (stderr, last line) | test |\n|---|---|---:|---|---|")
    print("\n".join(fault_rows(checkpoint)))
    print("\n## Hints, followed (issue 40 §3)\n")
    print("A hint is a promise: each test below makes the error, runs the command the hint names, and checks that "
          "the error is gone. Run here with pytest.\n")
    print("| the error | the hint names | followed by | result |\n|---|---|---|---|")
    print("\n".join(hint_rows()))


# (the error, the command its hint names, the test that follows the hint)
HINTS = (
    ("pretrain / features on a dataset rendered without a camera they read",
     "`lego-min render DATASET --image-size N --cameras ...` (a file that lacks a camera is rendered anew)",
     "tests/test_demos.py::test_the_render_and_collect_hints_fix_what_they_name"),
    ("features on observations that lost a camera's mask",
     "`lego-min render DATASET --replace` (every episode rendered again)",
     "tests/test_demos.py::test_the_render_and_collect_hints_fix_what_they_name"),
    ("an index.json whose length disagrees with the recording",
     "`lego-min collect --out DATASET` (rewrites the index)",
     "tests/test_demos.py::test_the_render_and_collect_hints_fix_what_they_name"),
    ("`study` on a run without a collection",
     "the pipeline of the study's own scale with its `--root`",
     "tests/test_studies.py::test_the_hint_of_a_study_without_a_collection_names_its_scale_and_folder_and_works"),
    ("`deploy --robot h12` without Unitree's SDK",
     "`lego-min eval` of the hand policy in simulation",
     "tests/test_h12.py::test_the_hint_without_unitrees_sdk_runs_the_hand_policy"),
)


def hint_rows() -> list[str]:
    import subprocess

    results: dict[str, str] = {}
    for test in dict.fromkeys(t for _, _, t in HINTS):
        run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", test],
                             cwd=TESTS.parent, capture_output=True, text=True)
        results[test] = "passed" if run.returncode == 0 else f"FAILED (exit {run.returncode})"
    return [f"| {error} | {named} | `{test}` | {results[test]} |" for error, named, test in HINTS]


def _last_line(text: str, *hide: tuple[str, str]) -> str:
    lines = [m for m in text.strip().splitlines() if m.strip()]
    line = lines[-1] if lines else ""
    for old, new in hide:
        line = line.replace(old, new)
    return line.replace("|", "\\|")[:300]


def fault_rows(checkpoint: Path) -> list[str]:
    """The classes of issue 40 that need a second process, a signal or a file made just so."""
    import signal

    from lego_min.cli import main as lego_min
    from lego_min.locks import FolderLock

    rows = []
    tmp = Path(tempfile.mkdtemp())
    hide = ((str(tmp), "<tmp>"), (str(checkpoint), "<checkpoint>"))

    def run(argv) -> tuple[int, str]:
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = lego_min([str(a) for a in argv])
        return code, err.getvalue()

    # §1: a second writer of one output folder (here the lock is held by this process: flock refuses a second
    # open file of the same lock even in one process, as it does between two)
    for command, argv in (("pretrain", ["pretrain", "--data", "synthetic", "--out", tmp / "m", "--steps", "1",
                                        "--synthetic-frames", "8", "--batch-size", "4", "--no-progress"]),
                          ("eval", ["eval", "--checkpoint", checkpoint, "--objects", "011_banana", "--out", tmp / "e"]),
                          ("pipeline", ["pipeline", "--profile", "smoke", "--root", tmp / "p"])):
        folder = Path(argv[argv.index("--out" if "--out" in argv else "--root") + 1])
        with FolderLock(folder, f"lego-min {command}"):
            code, err = run(argv)
        before = "nothing of the first run's removed or written"
        rows.append(f"| a second `{command}` into a folder another run is writing | refused; {before} | {code} | "
                    f"{_last_line(err, *hide)} | tests/test_locks.py, test_evaluate.py (train: test_policy.py) |")
    # §1: a deploy resumed into a folder of trials run under other settings (each changes a trial's outcome)
    from lego_min.deploy.loop import POLICY_FILE, DeployConfig, _check_same_run, _run_record
    from lego_min.errors import UserError

    served = {"weights": "0" * 64}  # what a server says it runs: the same policy both times
    folder = tmp / "deployed"
    (folder / "episodes").mkdir(parents=True)
    (folder / POLICY_FILE).write_text(json.dumps(_run_record(DeployConfig(), served)))
    try:
        _check_same_run(folder, _run_record(DeployConfig(seed=1), served))
        code, message = 0, "resumed"
    except UserError as error:
        code, message = 2, f"lego-min deploy: error: {error}"
    rows.append(f"| `deploy --seed 1` into a folder of trials run with `--seed 0` | refused before its first trial, nothing written | {code} | "
                f"{_last_line(message, *hide)} | tests/test_deploy.py |")
    # §2: an evaluation refused before its first trial leaves nothing, so its corrected rerun is not refused
    code, err = run(["eval", "--checkpoint", checkpoint, "--objects", "012_pineapple", "--out", tmp / "refused"])
    left = sorted(p.name for p in (tmp / "refused").iterdir()) if (tmp / "refused").exists() else []
    rows.append(f"| a refused `eval` | files left in its --out: {left or 'none'} | {code} | {_last_line(err, *hide)} | "
                "tests/test_evaluate.py |")
    # §4: a checkpoint edited to read other features than it was trained on (the test cases' edited_ckpt)
    import test_bad_inputs as cases

    cases._prepare(tmp, checkpoint)
    code, err = run(["eval", "--checkpoint", tmp / "edited_ckpt", "--objects", "011_banana", "--out", tmp / "e2"])
    rows.append(f"| a DetPool checkpoint whose config.json says `cls` | refused before any trial | {code} | "
                f"{_last_line(err, *hide)} | tests/test_policy.py |")
    # §5: Ctrl-C and SIGTERM while deploy waits for its server
    from helpers import interrupt_deploy_waiting_for_a_server

    for signum in (signal.SIGINT, signal.SIGTERM):
        status, err = interrupt_deploy_waiting_for_a_server(signum, tmp / "d", objects="011_banana")
        name = "Ctrl-C" if signum == signal.SIGINT else "SIGTERM"
        rows.append(f"| {name} while `deploy` waits for a server | one line, {len(err.strip().splitlines())} in all | "
                    f"{status} | {_last_line(err, *hide)} | tests/test_interrupts.py |")
    # §6: a file the user gives to a script
    sys.path.insert(0, str(TESTS.parent / "scripts"))
    import prepare_val_objects

    (tmp / "not_a.whl").write_text("not a wheel")
    for what, wheel in (("a missing --wheel", tmp / "missing.whl"), ("a --wheel that is not a zip", tmp / "not_a.whl")):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = prepare_val_objects.main(["--wheel", str(wheel), "--out", str(tmp / "objects")])
        rows.append(f"| {what} to scripts/prepare_val_objects.py | refused, nothing written | {code} | "
                    f"{_last_line(err.getvalue(), *hide)} | tests/test_val_objects.py |")
    return rows


if __name__ == "__main__":
    main()
