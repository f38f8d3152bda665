"""The `lego-min` command line.

Each sub-command lives next to the code it drives and is imported only when it is used, so
`lego-min toys` does not pay for importing torch and ManiSkill. A command is a function
`run(argv: list[str], prog: str) -> int | None` that parses its own arguments, normally with
`tyro.cli(SomeConfig, args=argv, prog=prog)` on a plain dataclass.
"""

from __future__ import annotations

import importlib
import os
import sys

# Raised with the path that could not be read or written: the path is the message.
_FILE_ERRORS = (FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError)
# Words of a renderer that cannot start. Not "sapien": SAPIEN also raises for a bad mesh, which is no set-up problem.
_RENDERER_WORDS = ("vulkan", "vk::", "vk_", "icd", "render device", "physical device")


def user_error_message(error: BaseException) -> str | None:
    """What to print for an error that is the user's input (no traceback), or None for a bug in lego-min.

    lego_min.errors.UserError and its subclasses name their input and the fix. An OS error about a path names
    the path. A renderer that cannot start is the machine's set-up: `lego-min doctor` checks it. Anything else,
    a plain ValueError from inside numpy included, is ours to fix and keeps its traceback.
    """
    from lego_min.errors import UserError

    if isinstance(error, UserError):
        return str(error)
    if isinstance(error, _FILE_ERRORS):
        what = {FileNotFoundError: "no such file or folder", FileExistsError: "it exists already",
                NotADirectoryError: "a file is in the way of a folder", IsADirectoryError: "it is a folder, not a file",
                PermissionError: "permission denied: choose a folder you can write (e.g. another --out), or fix its permissions"}
        if error.filename is None:  # raised by lego_min with its own message
            return str(error)
        kind = next(k for k in what if isinstance(error, k))
        return f"{error.filename}: {what[kind]}"
    if isinstance(error, RuntimeError) and any(word in str(error).lower() for word in _RENDERER_WORDS):
        return f"the renderer could not start ({error}). Run `lego-min doctor`: it checks Vulkan and names the fix."
    return None


# name -> ("module:function", one-line help). Order is the order the course meets them.
COMMANDS: dict[str, tuple[str, str]] = {
    "doctor": ("lego_min.doctor:run", "check Python, torch, numpy, ManiSkill, CPU rendering and the YCB assets"),
    "toys": ("lego_min.toys.cli:run", "sample Cézanne toys, export STL/meshes, draw the gallery (chapter 1)"),
    "collect": ("lego_min.sim.cli:run_collect", "collect grasp demonstrations in ManiSkill (chapter 2)"),
    "render": ("lego_min.sim.cli:run_render", "render observations for collected demos by replaying env states"),
    "pretrain": ("lego_min.vision.cli:run_pretrain", "MAE-pretrain the ViT on toy demo frames (chapter 3)"),
    "features": ("lego_min.vision.cli:run_features", "build the frozen-encoder feature cache (chapter 3)"),
    "train": ("lego_min.policy.cli:run_train", "train the LEGO policy (chapter 4)"),
    "eval": ("lego_min.policy.cli:run_eval", "closed-loop zero-shot evaluation on ycb16 (chapter 5)"),
    "demonstrator": ("lego_min.policy.evaluation.demonstrator:run", "the demos' grasp choice and planner on the trials of `lego-min eval`: the ceiling a policy is held to (chapter 5)"),
    "package": ("lego_min.policy.package:run", "a trained policy and its encoder in one small folder you can move, commit or serve"),
    "ensemble": ("lego_min.experiments.ensemble:run", "combine policy checkpoints into one that averages their action chunks"),
    "serve": ("lego_min.deploy.server:run_serve", "serve a policy checkpoint over a websocket, openpi's wire format (chapter 7)"),
    "deploy": ("lego_min.deploy.loop:run_deploy", "run a robot (the simulator or a DROID Franka) from a policy server (chapter 7)"),
    "export": ("lego_min.export.cli:run", "write demos in another format: `export lerobot` (a LeRobot v3.0 dataset)"),
    "quickstart": ("lego_min.quickstart:run", "the shipped course policy grasping four ycb16 objects, filmed (a few minutes)"),
    "study": ("lego_min.studies:run", "the paper's studies at CPU scale: robustness, similarity (chapter 6)"),
    "pipeline": ("lego_min.pipeline:run", "run the whole course pipeline at a profile's scale (quick, course, paper)"),
    "course": ("lego_min.course.cli:run_course", "build student chapters from solutions/, write notebooks"),
    "grade": ("lego_min.course.cli:run_grade", "grade a chapter's exercises and print the score table"),
    "hint": ("lego_min.course.cli:run_hint", "reveal the next code hint of an exercise, one at a time (`lego-min hint 3.2`)"),
}


# what to do after Ctrl-C: every long command writes its units of work as it finishes them and resumes from them
RESUME_HINT = "what was finished is kept; run the same command again to continue where it stopped"
RESUME_HINTS = {
    "train": "run the same command with --resume to continue from its last checkpoint",
    "pretrain": "an encoder is saved every --save-every steps; run it again with --overwrite to start over",
    "serve": "the server stopped",
}


def _usage() -> str:
    width = max(len(name) for name in COMMANDS)
    lines = ["usage: lego-min <command> [options]", "", "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "Run 'lego-min <command> --help' for a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in {"-h", "--help", "help"}:
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"lego-min: unknown command {name!r}.\n\n{_usage()}", file=sys.stderr)
        return 2
    target, _ = COMMANDS[name]
    module_name, function_name = target.split(":")
    from lego_min.interrupts import Interrupted, raise_on_sigterm

    raise_on_sigterm()
    function = getattr(importlib.import_module(module_name), function_name)
    try:
        result = function(rest, prog=f"lego-min {name}")
    except (KeyboardInterrupt, Interrupted) as stop:
        stop = stop if isinstance(stop, Interrupted) else Interrupted()
        if os.environ.get("LEGO_DEBUG"):
            raise
        print(f"lego-min {name}: interrupted ({stop.signal_name}): {str(stop) or RESUME_HINTS.get(name, RESUME_HINT)}",
              file=sys.stderr)
        return stop.exit_status
    except Exception as error:
        message = user_error_message(error)
        if message is None or os.environ.get("LEGO_DEBUG"):  # a bug: the traceback is what a report needs
            raise
        print(f"lego-min {name}: error: {message}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
