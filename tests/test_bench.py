"""`mmopt bench --quick` runs every benchmark and writes its table."""

import json
import shutil

import numpy as np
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
    if shutil.which("cc") or shutil.which("gcc"):  # the compiled variants ran, not skipped
        assert any("CasADi compiled (jit, map)" in n for n in names)
        assert "jit unavailable" not in capsys.readouterr().err


def test_bench_unknown_name_exits_2_with_one_line(tmp_path, capsys):
    assert main(["bench", "--only", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0]


@pytest.mark.parametrize("name", ["ur5_holonomic", "tiago_differential"])
def test_the_model_pink_is_timed_on_is_the_robot_mmopt_drives(name):
    # the per-robot QP benchmark gives pink the arm on a planar base: its gripper frame
    # is mmopt's gripper (the shoulder plus the arm's kinematics, on the base) at any joints
    import pinocchio as pin

    from mmopt.bench import PROBLEMS, _whole_body
    from mmopt.problem import load_problem

    problem = load_problem(PROBLEMS / f"{name}.toml")
    model, frame, q0 = _whole_body(problem)
    arm = problem.robot.urdf_arm()
    rng = np.random.default_rng(1)
    data = model.createData()
    for _ in range(5):
        q_arm = rng.uniform(arm.q_min, arm.q_max)
        q = np.r_[q0[:2], 0.0, q_arm]
        pin.framesForwardKinematics(model, data, q)
        ours = np.r_[q0[:2], 0.0] + arm.shoulder + arm.fk(q_arm[None])[0]
        assert np.allclose(data.oMf[model.getFrameId(frame)].translation, ours, atol=1e-12)
    assert model.nq == 3 + arm.dof and np.all(model.velocityLimit[3:] == arm.qd_max)
