"""Every notebook in notebooks/ runs top to bottom (nbclient), as python-control does in CI,
and every cell that draws shows its figure."""

import re
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
#: The notebooks that take under 20 s on 2 cores; the others are marked slow.
QUICK = {"02_robot.ipynb", "06_timeopt.ipynb"}


@pytest.mark.parametrize(
    "path",
    [
        pytest.param(p, marks=() if p.name in QUICK else pytest.mark.slow)
        for p in sorted(NOTEBOOKS.glob("*.ipynb"))
    ],
    ids=lambda p: p.name,
)
def test_notebook_runs(path):
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute()
    errors = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.output_type == "error"
    ]
    assert not errors
    # A cell that draws (a figure function of mmopt.plots, pyplot) must show an image: a
    # backend chosen behind the notebook's back (matplotlib.use) would leave it empty.
    draws = re.compile(r"\bfig_\w+\(|plt\.subplots|\.plot\(|\.imshow\(")
    blank = [
        k
        for k, c in enumerate(nb.cells)
        if c.cell_type == "code"
        and draws.search(c.source)
        and not any("image/png" in o.get("data", {}) for o in c.get("outputs", []))
    ]
    assert not blank, f"cells {blank} of {path.name} draw but show no figure"
