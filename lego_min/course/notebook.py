"""Turn a percent-format chapter (`# %%` cells) into a Jupyter notebook with nbformat."""

from __future__ import annotations

import re
from pathlib import Path

import nbformat

_CELL = re.compile(r"^# %%(?P<rest>.*)$")


def _markdown_source(lines: list[str]) -> str:
    text = []
    for line in lines:
        if line.startswith("# "):
            text.append(line[2:])
        elif line.rstrip() == "#":
            text.append("")
        else:
            text.append(line)
    return "\n".join(text).strip("\n")


def percent_to_notebook(text: str) -> nbformat.NotebookNode:
    """Split a percent-format script into code and markdown cells (outputs are left empty)."""
    cells: list[tuple[str, list[str]]] = [("code", [])]
    for line in text.splitlines():
        match = _CELL.match(line)
        if match:
            kind = "markdown" if "[markdown]" in match["rest"] else "code"
            cells.append((kind, []))
        else:
            cells[-1][1].append(line)
    notebook = nbformat.v4.new_notebook()
    notebook.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    for kind, lines in cells:
        if kind == "markdown":
            source = _markdown_source(lines)
            if source:
                notebook.cells.append(nbformat.v4.new_markdown_cell(source))
        else:
            source = "\n".join(lines).strip("\n")
            if source:
                notebook.cells.append(nbformat.v4.new_code_cell(source))
    return notebook


def write_notebooks(source_dir: Path, out_dir: Path, overwrite: bool = False) -> tuple[list[Path], list[Path]]:
    """Write one .ipynb per chapter file in `source_dir`; returns (written, kept). An existing notebook may hold a
    student's answers, so it is kept unless `overwrite`."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written, kept = [], []
    for path in sorted(Path(source_dir).glob("[0-9][0-9]_*.py")):
        target = out_dir / (path.stem + ".ipynb")
        if target.exists() and not overwrite:
            kept.append(target)
            continue
        nbformat.write(percent_to_notebook(path.read_text(encoding="utf-8")), target)
        written.append(target)
    return written, kept
