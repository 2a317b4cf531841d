"""Arms a URDF describes (example-robot-data's): their chain's kinematics against pinocchio's
own on the whole model, Jacobians against finite differences, the damped least-squares IK,
the refusals of what does not load, and a run of the paper's problem with a UR5."""

from pathlib import Path

import example_robot_data
import numpy as np
import pinocchio as pin
import pytest

from mmopt.cli import main
from mmopt.errors import ConfigError
from mmopt.problem import load_problem
from mmopt.robot.urdf import UrdfArmModel

DATA = Path(__file__).resolve().parent / "data" / "robots"
ROOT = Path(__file__).resolve().parents[1]
ARMS = [("ur5", "tool0"), ("panda", "panda_hand"), ("tiago", "arm_tool_link")]
MOUNT, RPY = (0.1, -0.2, 0.45), (0.0, 0.0, 0.3)


@pytest.fixture(scope="module", params=ARMS, ids=[a for a, _ in ARMS])
def arm(request):
    name, frame = request.param
    return name, frame, UrdfArmModel.load(name, gripper_frame=frame, mount=MOUNT, rpy=RPY)


def test_the_chains_fk_is_pinocchios_on_the_whole_model(arm):
    # the whole model, every other joint at its neutral value (as the chain locks them)
    name, frame, a = arm
    full = example_robot_data.load(name).model
    data = full.createData()
    rng = np.random.default_rng(0)
    R, t = pin.rpy.rpyToMatrix(*RPY), np.array(MOUNT)
    index = [full.idx_qs[full.getJointId(j)] for j in a.names]
    for q in rng.uniform(a.q_min, a.q_max, (5, a.dof)):
        q_full = pin.neutral(full)
        q_full[index] = q
        pin.framesForwardKinematics(full, data, q_full)
        expected = R @ data.oMf[full.getFrameId(frame)].translation + t - a.shoulder
        np.testing.assert_allclose(a.fk(q)[0], expected, atol=1e-12)


def test_the_position_jacobian_is_the_fks_derivative(arm):
    _, _, a = arm
    q = np.random.default_rng(1).uniform(a.q_min, a.q_max, (3, a.dof))
    h = 1e-7
    for k in range(len(q)):
        fd = np.stack(
            [(a.fk(q[k] + h * e) - a.fk(q[k] - h * e))[0] / (2 * h) for e in np.eye(a.dof)], 1
        )
        np.testing.assert_allclose(a.jacobian(q[k])[0], fd, atol=1e-7)


def test_the_shoulder_is_on_the_first_vertical_joint_at_the_next_joints_height():
    ur5 = UrdfArmModel.load("ur5", gripper_frame="tool0")
    # UR5: shoulder_pan at the base's origin, shoulder_lift 0.089159 m up
    np.testing.assert_allclose(ur5.shoulder, [0.0, 0.0, 0.089159], atol=1e-9)
    mounted = UrdfArmModel.load("ur5", gripper_frame="tool0", mount=(0.2, 0.0, 0.45))
    np.testing.assert_allclose(mounted.shoulder, [0.2, 0.0, 0.539159], atol=1e-9)


def test_the_damped_least_squares_ik_reaches_what_the_arm_can_reach():
    panda = UrdfArmModel.load("panda", gripper_frame="panda_hand")
    rng = np.random.default_rng(2)
    targets = panda.fk(rng.uniform(panda.q_min, panda.q_max, (20, panda.dof)))
    q, ok = panda.ik(targets, steps=300)
    assert ok.all()
    assert (q >= panda.q_min).all() and (q <= panda.q_max).all()
    np.testing.assert_allclose(panda.fk(q), targets, atol=1e-6)
    # a target beyond its reach is not reached, and says so
    _, ok = panda.ik(np.array([[3.0, 0.0, 0.0]]), steps=50)
    assert not ok.any()


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(model="no_such_robot", gripper_frame="tool0"), "robot.model"),
        (dict(model="ur5", gripper_frame="no_such_frame"), "robot.gripper_frame"),
        (dict(urdf="/nonexistent/arm.urdf", gripper_frame="tool0"), "robot.urdf"),
        (dict(model="ur5", gripper_frame="tool0", qd_max=(1.0, 1.0)), "robot.qd_max"),
    ],
)
def test_what_does_not_load_is_one_config_error_naming_the_field(kw, field):
    with pytest.raises(ConfigError) as err:
        UrdfArmModel.load(**kw)
    assert err.value.field == field and "\n" not in str(err.value)


def test_a_problem_files_robot_is_data_and_a_bad_one_is_one_line(tmp_path, capsys):
    text = (DATA / "ur5_holonomic.toml").read_text()
    problem = load_problem(DATA / "ur5_holonomic.toml")
    r = problem.robot
    assert r.arm == "urdf" and r.model == "ur5" and r.mount == (0.0, 0.0, 0.45)
    assert len(r.qd_max) == 6 and r.qd_max[0] == 3.15  # the URDF's limits
    assert problem.with_fields({}) == problem  # the file's data round-trips
    for old, new, field in (
        ('gripper_frame = "tool0"', 'gripper_frame = "wrist"', "robot.gripper_frame"),
        ('model = "ur5"', 'model = "ur55"', "robot.model"),
        ("[robot]", '[robot]\nbase = "legged"', "robot.base"),
        ("[robot]", "[robot]\nmount_z = 1.0", "robot.mount_z"),
    ):
        bad = tmp_path / "bad.toml"
        bad.write_text(text.replace(old, new, 1))
        assert main(["run", str(bad), "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and field in err[0] and "Traceback" not in err[0], err
    # the QP controller drives it too
    short = tmp_path / "short.toml"
    short.write_text(text.replace("t_max = 250.0", "t_max = 2.0"))
    assert main(["run", str(short), "--controller", "qp", "--quiet"]) == 0


def test_the_papers_problem_with_a_ur5_keeps_the_bands_and_r_l(tmp_path):
    from mmopt.experiment import run_problem

    problem = load_problem(DATA / "ur5_holonomic.toml").with_fields({"sim.t_max": 40.0})
    run = run_problem(problem, None, figures=False)
    m, frame = run.metrics, run.trace.frame
    assert m.bound14_margin > 0.0 and m.min_obstacle_clearance > problem.field.r_l
    assert m.max_tracking_error < 0.05 and m.s_final > 0.5  # it follows the path
    assert [f"q{k}" for k in range(1, 7)] == [c for c in frame.columns if c.startswith("q")]
    # the gripper is the UR5's forward kinematics of the joints reached, not the command
    arm = problem.robot.urdf_arm()
    q = frame[[f"q{k}" for k in range(1, 7)]].to_numpy()[-5:]
    g = frame[["g_x", "g_y", "g_z"]].to_numpy()[-5:]
    b = np.c_[frame[["b_x", "b_y"]].to_numpy()[-5:], np.zeros(5)]
    np.testing.assert_allclose(arm.fk(q), g - b, atol=1e-9)
    assert m.t_star is not None and m.t_star < m.t_final  # toppra on its six joints


def test_the_ik_reaches_every_reachable_target_the_nominal_start_alone_misses():
    arm = UrdfArmModel.load("tiago", gripper_frame="arm_tool_link")
    q = np.random.default_rng(3).uniform(arm.q_min, arm.q_max, (60, arm.dof))
    targets = arm.fk(q)  # reachable by construction
    _, alone = arm.ik(targets, restarts=0)
    assert not alone.all()  # (from the nominal joints alone, some are missed)
    reached, ok = arm.ik(targets)
    assert ok.all() and np.abs(arm.fk(reached) - targets).max() < 1e-6
    assert (reached >= arm.q_min).all() and (reached <= arm.q_max).all()


def test_an_arm_swapped_into_a_problem_takes_its_own_urdfs_limits():
    problem = load_problem(DATA / "ur5_holonomic.toml")
    panda = problem.with_fields({"robot.model": "panda", "robot.gripper_frame": "panda_hand"})
    assert len(panda.robot.qd_max) == 7 and panda.robot.qd_max[0] == 2.175  # the Panda's URDF
    slow = problem.with_fields({"robot.qd_max": [1.0] * 6})  # a limit given stays given
    assert slow.robot.qd_max == (1.0,) * 6 and slow.with_fields({}) == slow


def test_a_frame_named_like_its_joint_is_the_links():
    arm = UrdfArmModel.load("z1", gripper_frame="gripperStator")  # a joint and a link of one name
    assert arm.model.frames[arm.frame].type == pin.FrameType.BODY


def test_a_run_that_breaks_the_bands_or_enters_r_l_says_so():
    from types import SimpleNamespace

    from mmopt.cli import _broken

    problem = load_problem(DATA / "ur5_holonomic.toml")
    held = SimpleNamespace(bound14_margin=0.1, min_obstacle_clearance=0.4, thm21_margin=None)
    assert _broken(held, problem) == []
    broke = SimpleNamespace(bound14_margin=-0.004, min_obstacle_clearance=0.2, thm21_margin=-0.1)
    said = _broken(broke, problem)
    assert len(said) == 3 and "eq. (14)" in said[0] and "R_L entered" in said[1]


def test_a_start_outside_the_bands_is_warned_of(tmp_path):
    text = (ROOT / "problems" / "ur5_holonomic.toml").read_text()
    ur10 = tmp_path / "ur10.toml"  # the UR10's derived R_min (0.605 m) passes the start's 0.6
    ur10.write_text(text.replace('model = "ur5"', 'model = "ur10"'))
    with pytest.warns(UserWarning, match="outside the bands"):
        load_problem(ur10)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_problem(ROOT / "problems" / "ur5_holonomic.toml")  # (its own start is inside)


def test_a_cases_ik_is_the_same_alone_as_in_a_batch():
    # a rollout's start (a batch) and its replay (alone) must be the same run
    arm = UrdfArmModel.load("tiago", gripper_frame="arm_tool_link")
    targets = arm.fk(np.random.default_rng(5).uniform(arm.q_min, arm.q_max, (12, arm.dof)))
    together, ok = arm.ik(targets)
    for k in range(len(targets)):
        alone, ok_k = arm.ik(targets[k : k + 1])
        assert ok_k[0] == ok[k] and np.array_equal(alone[0], together[k])
