"""Execute every notebook here top to bottom and save it with its outputs (figures too).

    .venv/bin/python notebooks/run_all.py [NAME.ipynb ...]

The committed notebooks are this script's output; ``tests/test_notebooks.py`` runs them
the same way (nbclient) and checks that each figure cell drew its figure.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent


def run(path: Path, timeout: int = 900) -> nbformat.NotebookNode:
    """``path`` executed in a fresh kernel, from the notebooks' folder."""
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(HERE)}}
    )
    client.execute()
    return nb


def main(names: list[str]) -> int:
    paths = [HERE / n for n in names] if names else sorted(HERE.glob("*.ipynb"))
    for path in paths:
        t0 = time.perf_counter()
        nb = run(path)
        nbformat.validator.normalize(nb)
        nbformat.write(nb, path)
        print(f"{path.name}: {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
