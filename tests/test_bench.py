"""`mmopt bench --quick` runs every benchmark and writes its table."""

import json

import pytest

from mmopt.cli import main


@pytest.mark.slow
def test_bench_quick_writes_json_and_markdown(tmp_path, capsys):
    assert main(["bench", "--quick", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "bench.json").read_text())
    assert report["machine"]["cores"] >= 1
    assert "numpy" in report["machine"]["packages"]
    names = [e["name"] for e in report["benchmarks"]]
    for topic in (
        "arm_coordination",
        "simulator",
        "Puma560.ik",
        "QP controller tick",
        "QP solve, OSQP kept warm",
        "sweep of",
        "closed-loop evaluation",
        "bound searches at",
        "toppra",
        "ur5: gripper + Jacobian",
    ):
        assert any(topic in n for n in names), topic
    for e in report["benchmarks"]:
        assert e["value"] > 0
        if e["baseline"] is not None:
            assert e["baseline_value"] > 0
    assert "| benchmark |" in (tmp_path / "bench.md").read_text()
    assert "<table>" in (tmp_path / "bench.html").read_text()
    for e in report["benchmarks"]:  # an aim says whether it was met
        assert (e["at_least"] is None) == (e["aim"] is None)


def test_bench_unknown_name_exits_2_with_one_line(tmp_path, capsys):
    assert main(["bench", "--only", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0]
