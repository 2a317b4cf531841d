"""Results are written whole or not at all."""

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
