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

def _user_errors() -> tuple[type[BaseException], ...]:
    from lego_min.locks import FolderBusyError
    from lego_min.sim.recording import DatasetError

    return (FileNotFoundError, FileExistsError, NotADirectoryError, ValueError, DatasetError, FolderBusyError)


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
    "serve": ("lego_min.deploy.server:run_serve", "serve a policy checkpoint over a websocket, openpi's wire format (chapter 7)"),
    "deploy": ("lego_min.deploy.loop:run_deploy", "run a robot (the simulator or a DROID Franka) from a policy server (chapter 7)"),
    "pipeline": ("lego_min.pipeline:run", "run the whole course pipeline at a profile's scale (quick, course, paper)"),
    "course": ("lego_min.course.cli:run_course", "build student chapters from solutions/, write notebooks"),
    "grade": ("lego_min.course.cli:run_grade", "grade a chapter's exercises and print the score table"),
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
    function = getattr(importlib.import_module(module_name), function_name)
    try:
        result = function(rest, prog=f"lego-min {name}")
    except _user_errors() as error:
        # Bad input (a missing file, a value out of range, a corrupt dataset): the message names the problem
        # and the fix, so print it without a traceback. LEGO_DEBUG=1 shows the traceback too.
        if os.environ.get("LEGO_DEBUG"):
            raise
        print(f"lego-min {name}: error: {error}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
