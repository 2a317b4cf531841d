"""The reports' HTML pages: their Markdown rendered, figures embedded, paths linked."""

import base64
from pathlib import Path

import numpy as np
import pytest
from browser import Elements, dom, near, screenshot

from mmopt import InputError
from mmopt.htmlpage import render_page, write_page
from mmopt.io import cell
from mmopt.problem import load_problem
from mmopt.replay3d import COLOURS, replay_html, write_replay
from mmopt.reproduce import _linked
from mmopt.sim import simulate

PNG = base64.b64decode(
    "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk+M9QDwADhgGAWjR9awAAAABJRU5ErkJggg=="
)


def test_a_report_page_has_its_tables_rendered_and_its_figures_embedded(tmp_path):
    figure = tmp_path / "fig.png"
    figure.write_bytes(PNG)
    md = (
        "# Report\n\n| a | why |\n|---|---|\n"
        f"| 1 | {cell('escape on | outside the set')} |\n\n"
        "**holds**; replay: `mmopt replay p.toml --s 1`\n"
    )
    page = render_page("t", md, [("a figure", figure)])
    assert "<table>" in page and "<strong>holds</strong>" in page
    assert "|---|" not in page and "**" not in page
    assert page.count("<td>") == 2  # the escaped | stays inside its cell
    assert "data:image/png;base64," + base64.b64encode(PNG).decode() in page
    assert "<code>mmopt replay p.toml --s 1</code>" in page  # copyable by a click
    assert write_page(tmp_path / "p.html", "t", md).read_text(encoding="utf-8") == render_page(
        "t", md
    )


def test_the_results_index_links_what_exists_to_its_html_twin(tmp_path):
    (tmp_path / "paper" / "verify").mkdir(parents=True)
    (tmp_path / "paper" / "verify" / "verification.md").write_text("x")
    (tmp_path / "paper" / "verify" / "verification.html").write_text("x")
    (tmp_path / "paper" / "reactive").mkdir()
    text = _linked(
        "`paper/verify/verification.md`, `paper/reactive/`, `gone/x.md`, `name`", tmp_path
    )
    assert "[`paper/verify/verification.md`](paper/verify/verification.html)" in text
    assert "[`paper/reactive/`](paper/reactive)" in text
    assert "`gone/x.md`," in text and text.endswith("`name`")


# ------------------------------------------------------------------ in headless Chromium
RESULTS = Path(__file__).resolve().parent.parent / "results"
PROBLEMS = RESULTS.parent / "problems"


def _figure(tmp_path: Path) -> Path:
    import matplotlib.figure

    fig = matplotlib.figure.Figure(figsize=(2, 1.5))
    fig.add_subplot().plot([0, 1], [0, 1])
    fig.savefig(tmp_path / "fig.png")
    return tmp_path / "fig.png"


def test_a_report_page_in_chromium_has_its_tables_and_its_figures_load(tmp_path):
    md = "# Report\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n`mmopt run p.toml`\n"
    page = write_page(tmp_path / "p.html", "t", md, [("a figure", _figure(tmp_path))])
    seen = Elements(dom(page, tmp_path / "profile"))
    assert seen.tags.get("table") == 1 and seen.tags.get("td") == 2
    assert seen.body.get("data-figures") == "1/1"


@pytest.mark.parametrize(
    "page", ["paper_experiment/verify/verification.html", "index.html"], ids=["verify", "index"]
)
def test_the_committed_reports_open_in_chromium_with_tables_figures_and_live_links(page, tmp_path):
    path = RESULTS / page
    if not path.exists():
        pytest.skip(f"results/{page} is written by mmopt reproduce")
    seen = Elements(dom(path, tmp_path / "profile"))
    assert seen.tags.get("table", 0) >= 1
    loaded, total = seen.body["data-figures"].split("/")
    assert loaded == total
    local = [h for h in seen.links if not h.startswith(("http:", "https:", "#", "data:"))]
    missing = [h for h in local if not (path.parent / h).exists()]
    assert not missing, f"{page} links to files that do not exist: {missing}"
    shot = screenshot(path, tmp_path / "page.png", tmp_path / "profile")
    assert shot.std() > 0.05  # drawn, not a blank page


@pytest.fixture(scope="module")
def short_run():
    problem = load_problem(PROBLEMS / "paper_experiment.toml").with_fields({"sim.t_max": 3.0})
    return problem, simulate(problem)


def test_a_3d_replay_is_one_file_the_same_byte_for_byte(short_run, tmp_path):
    problem, trace = short_run
    a = write_replay(problem, trace, tmp_path / "a.html").read_bytes()
    b = write_replay(problem, trace, tmp_path / "b.html").read_bytes()
    assert a == b
    text = a.decode()
    assert "<script src" not in text and "http" not in text.split("<script>")[0]
    ideal = problem.with_fields({"robot.arm": "ideal", "sim.t_max": 0.5})
    with pytest.raises(InputError, match="ideal arm"):
        replay_html(ideal, simulate(ideal))


def test_the_3d_replay_in_chromium_shows_the_robot(short_run, tmp_path):
    problem, trace = short_run
    page = write_replay(problem, trace, tmp_path / "replay3d.html")
    seen = Elements(dom(page, tmp_path / "profile"))
    assert int(seen.body["data-replay-commands"]) > 20  # every scene command was handled
    shot = screenshot(page, tmp_path / "replay3d.png", tmp_path / "profile")
    assert near(shot, COLOURS["base"], 0.2) > 500  # the XR4000 base
    assert near(shot, COLOURS["link"], 0.15) > 200  # the Puma's links


@pytest.fixture(scope="module", params=["ur5_holonomic", "tiago_differential"])
def robot_run(request):
    problem = load_problem(PROBLEMS / f"{request.param}.toml").with_fields({"sim.t_max": 8.0})
    return problem, simulate(problem)


def test_a_urdf_arms_replay_draws_its_meshes_where_the_run_put_its_gripper(robot_run):
    # Each of the URDF's visual objects is in the scene once, and the meshes are posed by
    # the same joints, mount and heading as mmopt's gripper: pinocchio's gripper frame,
    # carried by the pose the replay gives the base, is the trace's gripper.
    import pinocchio as pin

    from mmopt.replay3d import _Scene, _urdf_scene
    from mmopt.robot.urdf import load_visuals

    problem, trace = robot_run
    robot, arm = problem.robot, problem.robot.urdf_arm()
    model, visuals = load_visuals(robot.model, robot.urdf, arm)
    scene = _Scene()
    poses, top = _urdf_scene(scene, problem, trace)
    shapes = [c for c in scene.commands if b"/mmopt/arm/" in c and b"set_object" in c]
    assert len(shapes) == len(visuals.geometryObjects)
    data = model.createData()
    frame = model.getFrameId(arm.model.frames[arm.frame].name)
    mounted = pin.SE3(arm.mount_rotation, arm.mount_translation)
    f = trace.frame
    for i in np.linspace(0, len(f) - 1, 6).astype(int):
        base = pin.SE3(poses(int(i))["/mmopt/base"])
        q = f[[f"q{j}" for j in range(1, arm.dof + 1)]].to_numpy()[i]
        pin.framesForwardKinematics(model, data, q)
        drawn = (base * mounted * data.oMf[frame]).translation
        g = f[["g_x", "g_y", "g_z"]].to_numpy()[i] + np.array([0.0, 0.0, top])
        assert np.allclose(drawn, g, atol=1e-9), (i, drawn, g)


def test_a_urdf_arms_replay_in_chromium_handles_every_mesh(robot_run, tmp_path):
    problem, trace = robot_run
    page = write_replay(problem, trace, tmp_path / "replay3d.html")
    seen = Elements(dom(page, tmp_path / "profile"))
    assert int(seen.body["data-replay-commands"]) > 20  # every command, every mesh, handled
    shot = screenshot(page, tmp_path / "replay3d.png", tmp_path / "profile")
    assert shot.std() > 0.05  # drawn, not a blank page
