"""A chapter's notebook really runs (issue 11): chapter 1's solutions, as the notebook a student opens,
executed by nbclient in a Jupyter kernel in quick mode; its figures are drawn inline."""

from __future__ import annotations

import os

import pytest

from lego_min.paths import REPO_ROOT


@pytest.mark.slow
def test_chapter01_notebook_executes_with_inline_figures(tmp_path):
    import nbformat
    from nbclient import NotebookClient

    from lego_min.course.notebook import percent_to_notebook

    notebook = percent_to_notebook((REPO_ROOT / "solutions" / "01_toys.py").read_text())
    environment = {"LEGO_QUICK": "1", "LEGO_DATA": str(tmp_path), "OMP_NUM_THREADS": "1"}
    saved = {k: os.environ.get(k) for k in environment}
    os.environ.update(environment)  # the kernel inherits this process's environment
    try:
        NotebookClient(notebook, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    finally:
        for key, value in saved.items():
            os.environ.pop(key) if value is None else os.environ.__setitem__(key, value)
    errors = [o for c in notebook.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    images = [o for c in notebook.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 5  # four figures and the gallery, inline
    assert (tmp_path / "ch01" / "toys" / "scene.html").exists()
    nbformat.validate(notebook)
