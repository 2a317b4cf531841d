"""Results are written whole or not at all."""

from pathlib import Path

import pytest

from mmopt.io import write_json, write_text


def test_a_write_that_fails_leaves_the_old_file_whole(tmp_path, monkeypatch):
    """A disk that fills half-way through a report: the report as it was, nothing beside."""
    target = tmp_path / "report.md"
    write_text(target, "the old report\n")
    real = type(target).write_text

    def full_disk(self, text, *args, **kwargs):
        real(self, text[: len(text) // 2], *args, **kwargs)
        raise OSError(28, "No space left on device", str(self))

    monkeypatch.setattr(type(target), "write_text", full_disk)
    with pytest.raises(OSError, match="No space left"):
        write_text(target, "a new report, twice as long as the old one\n")
    with pytest.raises(OSError):
        write_json(target.with_suffix(".json"), {"a": 1})
    monkeypatch.undo()
    assert target.read_text() == "the old report\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.md"]


def test_a_write_replaces_the_file_whole(tmp_path):
    target = tmp_path / "r.json"
    write_json(target, {"x": float("nan"), "y": [1.0, float("inf")]})
    assert target.read_text() == '{\n  "x": null,\n  "y": [\n    1.0,\n    null\n  ]\n}\n'
    write_text(target, "short\n")
    assert target.read_text() == "short\n" and len(list(tmp_path.iterdir())) == 1


def test_a_figure_or_a_trace_whose_write_fails_leaves_the_old_file_whole(tmp_path, monkeypatch):
    """The figures (matplotlib writes them by the file's suffix) and the traces' Parquet
    are written as the reports are: a failure half-way leaves the old file, nothing beside."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import pandas as pd
    import pyarrow.parquet as pq

    from mmopt.io import save_figure
    from mmopt.sim.trace import Trace

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    png = tmp_path / "figure.png"
    save_figure(fig, png, 50)
    old = png.read_bytes()
    assert old.startswith(b"\x89PNG")
    real = type(fig).savefig

    def full_disk(self, fname, *args, **kwargs):
        real(self, fname, *args, **kwargs)
        with open(fname, "r+b") as f:
            f.truncate(100)
        raise OSError(28, "No space left on device", str(fname))

    monkeypatch.setattr(type(fig), "savefig", full_disk)
    with pytest.raises(OSError, match="No space left"):
        save_figure(fig, png, 50)
    monkeypatch.undo()
    plt.close(fig)
    assert png.read_bytes() == old

    trace = Trace(pd.DataFrame({"t": np.arange(3.0), "s": np.zeros(3)}), {"name": "x"})
    target = tmp_path / "trace.parquet"
    trace.to_parquet(target)
    before = target.read_bytes()

    def half(table, where, *args, **kwargs):
        Path(where).write_bytes(b"PAR1 cut short")
        raise OSError(28, "No space left on device", str(where))

    monkeypatch.setattr(pq, "write_table", half)
    with pytest.raises(OSError, match="No space left"):
        trace.to_parquet(target)
    monkeypatch.undo()
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figure.png", "trace.parquet"]
