"""A percent-format chapter (`# %%` cells) and its Jupyter notebook, both ways.

In work/ each chapter's notebook is paired with its script (jupytext's `formats: ipynb,py:percent`): with
jupytext in Jupyter (the `notebook` extra), saving the notebook rewrites the script. Without it, `lego-min
grade N` finds the notebook newer than the script and writes the notebook's cells into the script first
(`sync_notebook`), so answers written in either place are the ones graded.
"""

from __future__ import annotations

import os
import re
import shutil
import time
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


PAIRING = {"formats": "ipynb,py:percent"}  # jupytext: the notebook and the script beside it are one document


def percent_to_notebook(text: str, paired: bool = False) -> nbformat.NotebookNode:
    """Split a percent-format script into code and markdown cells (outputs are left empty); `paired` records
    the jupytext pairing with the script of the same name."""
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
    if paired:
        notebook.metadata["jupytext"] = dict(PAIRING)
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


def notebook_to_percent(notebook: nbformat.NotebookNode) -> str:
    """The notebook as a percent-format script: each markdown cell commented out under `# %% [markdown]`."""
    parts = []
    for i, cell in enumerate(notebook.cells):
        source = cell.source if isinstance(cell.source, str) else "".join(cell.source)
        if cell.cell_type == "markdown":
            lines = [("# " + line) if line.strip() else "#" for line in source.splitlines()]
            parts.append("# %% [markdown]\n" + "\n".join(lines))
        elif cell.cell_type == "code":
            # the first cell of a chapter is its header (comments and imports before the first `# %%`)
            parts.append(source if i == 0 else "# %%\n" + source)
    return "\n\n".join(parts) + "\n"


def sync_notebook(script: Path, backups: Path | None = None) -> Path | None:
    """If the notebook beside `script` (same name, .ipynb) was saved after it, write the notebook's cells into
    the script, keeping the old script under `backups` (default: <folder>/.backups/). Returns the backup, or None
    when there was nothing to do."""
    script = Path(script)
    notebook_path = script.with_suffix(".ipynb")
    if not notebook_path.exists() or (script.exists() and notebook_path.stat().st_mtime <= script.stat().st_mtime):
        return None
    backups = Path(backups) if backups is not None else script.parent / ".backups"
    backups.mkdir(parents=True, exist_ok=True)
    backup = backups / f"{script.stem}.{time.strftime('%Y%m%d-%H%M%S')}.py"
    if script.exists():
        shutil.copy2(script, backup)
    script.write_text(notebook_to_percent(nbformat.read(notebook_path, as_version=4)), encoding="utf-8")
    stat = notebook_path.stat()
    os.utime(script, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # in sync again: neither is the newer one
    return backup


def write_notebooks(source_dir: Path, out_dir: Path, overwrite: bool = False) -> tuple[list[Path], list[Path]]:
    """Write one .ipynb per chapter file in `source_dir`; returns (written, kept). An existing notebook may hold a
    student's answers, so it is kept unless `overwrite`. Notebooks written beside their scripts are paired."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written, kept = [], []
    for path in sorted(Path(source_dir).glob("[0-9][0-9]_*.py")):
        target = out_dir / (path.stem + ".ipynb")
        if target.exists() and not overwrite:
            kept.append(target)
            continue
        paired = Path(out_dir).resolve() == Path(source_dir).resolve()
        nbformat.write(percent_to_notebook(path.read_text(encoding="utf-8"), paired=paired), target)
        if paired:  # born together: only a later save of the notebook makes it the newer of the pair
            os.utime(target, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns))
        written.append(target)
    return written, kept
