"""Figures in the chapters: always saved as PNG files, and drawn inline when the chapter runs as a notebook.

A chapter run as a script (`python chapters/NN_*.py`, the chapter tests) has no display: matplotlib's
file-only Agg backend. In Jupyter the notebook's inline backend stays, so `show` draws each figure there.
"""

from __future__ import annotations

import sys
from pathlib import Path


def in_notebook() -> bool:
    """True inside a Jupyter kernel (the chapter opened as a notebook)."""
    return "ipykernel" in sys.modules


def pyplot():
    """matplotlib.pyplot, on the Agg backend outside a notebook (so a script never opens a window)."""
    import matplotlib

    if not in_notebook():
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def show(fig, path: str | Path | None = None, dpi: int = 110) -> None:
    """Save `fig` to `path` (if given), draw it inline in a notebook, then close it."""
    import matplotlib.pyplot as plt

    if path is not None:
        fig.savefig(path, dpi=dpi)
    if in_notebook():
        from IPython.display import display

        display(fig)
    plt.close(fig)
