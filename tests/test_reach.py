"""An arm's reach and the bands derived from it: the rule on the Puma 560 against the
paper's bands, a URDF arm's sampled reach against fresh samples, the default bands of a
URDF problem, the refusal of bands beyond the reach, and ``mmopt robot``."""

import json
from dataclasses import astuple
from pathlib import Path

import numpy as np
import pytest

from mmopt.cli import main
from mmopt.errors import ConfigError
from mmopt.params import Bands
from mmopt.problem import load_problem
from mmopt.robot.reach import derived_bands, sampled_reach
from mmopt.robot.urdf import UrdfArmModel
from mmopt.robot.workspace import reach

DATA = Path(__file__).resolve().parent / "data" / "robots"
PAPER = Path(__file__).resolve().parents[1] / "problems" / "paper_experiment.toml"


def test_the_rule_gives_the_papers_bands_on_the_puma_within_12_mm():
    derived = np.array(astuple(derived_bands(reach())))
    assert np.abs(derived - np.array(astuple(Bands()))).max() <= 0.012
    # (the rule is not the paper's bands written down: another reach, other bands)
    assert derived_bands(reach()._replace(d_max=1.0)).r_max == pytest.approx(0.9)


@pytest.mark.parametrize(("name", "frame"), [("ur5", "tool0"), ("panda", "panda_hand")])
def test_a_sampled_reach_holds_every_fresh_sample_and_is_refined_past_them(name, frame):
    arm = UrdfArmModel.load(name, gripper_frame=frame)
    r = sampled_reach(arm, samples=2000, seed=0)
    q = np.random.default_rng(1).uniform(arm.q_min, arm.q_max, (20000, arm.dof))
    d = np.linalg.norm(arm.fk(q), axis=1)
    assert d.max() <= r.d_max <= 1.05 * d.max()  # the refinement finds more than sampling
    assert r.d_min <= d.min()


def test_a_urdf_problem_without_bands_takes_the_derived_ones_and_bands_beyond_reach_are_refused(
    tmp_path,
):
    text = (DATA / "ur5_holonomic.toml").read_text()
    start, end = text.index("[bands]"), text.index("[field]")
    bare = tmp_path / "bare.toml"
    bare.write_text(text[:start] + text[end:])
    problem = load_problem(bare)
    assert problem.bands == problem.robot.derived_bands() != Bands()
    far = tmp_path / "far.toml"
    far.write_text(text.replace("r_max = 0.80", "r_max = 0.99"))
    with pytest.raises(ConfigError) as err:
        load_problem(far)
    assert "bands.r_max" in str(err.value) and "ur5's reach" in str(err.value)
    load_problem(DATA / "ur5_holonomic.toml")  # (its own bands are within the reach)


@pytest.mark.parametrize("file", [PAPER, DATA / "ur5_differential.toml"], ids=["puma", "ur5"])
def test_mmopt_robot_prints_the_robot_and_writes_its_workspace(file, tmp_path, capsys):
    assert main(["robot", str(file), "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "bands derived [m]" in text and "reach about the shoulder" in text
    written = json.loads((tmp_path / "robot.json").read_text())
    problem = load_problem(file)
    assert written["bands"]["r_max"] == problem.bands.r_max
    assert len(written["joints"]) == 6 and (tmp_path / "workspace.png").stat().st_size > 10_000
