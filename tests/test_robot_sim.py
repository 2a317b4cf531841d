"""The Puma 560 driving the simulator: IK to joints, servo, pinocchio FK back."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mmopt.problem import RobotSettings, load_problem
from mmopt.robot.arm import PumaArm
from mmopt.sim import simulate
from mmopt.sim.metrics import compute_metrics

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


@pytest.fixture(scope="module")
def paper():
    return load_problem(PROBLEMS / "paper_experiment.toml")


def test_paper_problem_uses_the_puma_and_matches_the_ideal_arm(paper):
    assert paper.robot.arm == "puma560"
    short = replace(paper, sim=replace(paper.sim, t_max=40.0))
    puma = simulate(short)
    ideal = simulate(replace(short, robot=RobotSettings(arm="ideal")))
    assert puma.info["arm"] == "PumaArm"
    # Every tick: closed-form IK to joints, then the forward kinematics back to the gripper.
    assert np.abs(puma.xyz("g") - ideal.xyz("g")).max() < 1e-9
    f = puma.frame
    # The joints the trace records put the gripper where pinocchio's FK says (every 50th).
    from mmopt.robot.model import WholeBody

    body = WholeBody(PumaArm().puma)
    origin = np.array([0.0, 0.0, body.mount_height]) + body.puma.shoulder
    for row in f.iloc[::50].itertuples():
        q = np.array([getattr(row, f"q{i}") for i in range(1, 7)])
        T = body.fk(body.configuration(np.array([row.b_x, row.b_y, 0.0]), q))
        wrist = T[:3, 3] - origin
        np.testing.assert_allclose(wrist, [row.g_x, row.g_y, row.g_z], atol=1e-9)
    assert {f"q{i}" for i in range(1, 7)} <= set(f.columns)
    assert f["ik_unreachable"].max() == 0 and f["joint_speed_limited"].max() == 0
    assert f[["sing_shoulder", "sing_elbow", "sing_wrist"]].min().min() > 0.05
    m = compute_metrics(puma, short)
    assert m.arm.ik_unreachable_ticks == 0 and m.arm.speed_limited_ticks == 0
    assert (
        min(
            m.arm.min_singularity_shoulder, m.arm.min_singularity_elbow, m.arm.min_singularity_wrist
        )
        > 0.05
    )


def test_pd_servo_lags_but_tracks(paper):
    short = replace(paper, sim=replace(paper.sim, t_max=40.0), robot=RobotSettings(servo="pd"))
    trace = simulate(short)
    exact = simulate(replace(short, robot=RobotSettings(servo="exact")))
    e_pd, e_exact = trace.col("err"), exact.col("err")
    assert np.median(e_exact) < np.median(e_pd) < 0.05


def test_unreachable_command_is_recorded_and_the_arm_holds():
    arm = PumaArm()
    assert arm.reset(np.array([[0.6, 0.0, 0.0], [0.6, 0.1, 0.0]])).all()
    q0 = arm.q.copy()
    arm.command(np.array([[3.0, 0.0, 0.0], [0.6, 0.1, 0.0]]), 1 / 65)
    np.testing.assert_array_equal(arm.unreachable, [1, 0])  # each arm its own count
    np.testing.assert_array_equal(arm.q, q0)
    np.testing.assert_array_equal(arm.diagnostics()["ik_unreachable"], [1.0, 0.0])


def test_joint_speed_limits_hold():
    arm = PumaArm()
    arm.reset(np.array([[0.6, 0.0, 0.0]]))
    q0 = arm.q.copy()
    arm.command(np.array([[0.0, 0.6, 0.0]]), 1 / 65)  # a quarter turn of joint 1 in one tick
    assert arm.speed_limited.all()
    assert np.all(np.abs(arm.q - q0) <= arm.puma.qd_max / 65 + 1e-15)


def test_stretched_arm_is_reported_not_crashed_into():
    arm = PumaArm()
    arm.reset(np.array([[0.6, 0.0, 0.0]]))
    reach = np.hypot(0.4318 + np.hypot(0.0203, 0.4318), 0.15005)
    for _ in range(400):  # towards the edge of the reach sphere, then past it
        arm.command(np.array([[reach - 1e-6, 0.0, 0.0]]), 1 / 65)
    d = arm.diagnostics()
    assert d["sing_elbow"][0] < 1e-2
    arm.command(np.array([[reach + 0.05, 0.0, 0.0]]), 1 / 65)
    assert arm.unreachable[0] == 1 and np.isfinite(arm.q).all()


def test_joint_speed_limits_come_from_the_problem_file(tmp_path):
    """[robot] qd_max replaces the assumed limits: slow joints lag the gripper commands."""
    text = (PROBLEMS / "paper_experiment.toml").read_text()
    file = tmp_path / "slow.toml"
    file.write_text(text + "\n[robot]\nqd_max = [0.05, 0.05, 0.05, 0.05, 0.05, 0.05]\n")
    slow = load_problem(file)
    assert slow.robot.qd_max == (0.05,) * 6 and slow.robot.puma().qd_max.tolist() == [0.05] * 6
    runs = []
    for p in (load_problem(PROBLEMS / "paper_experiment.toml"), slow):
        short = replace(p, sim=replace(p.sim, t_max=20.0))
        runs.append(compute_metrics(simulate(short), short))
    assert runs[0].arm.speed_limited_ticks == 0
    assert runs[1].arm.speed_limited_ticks > 100
    assert runs[1].max_tracking_error > 2 * runs[0].max_tracking_error
