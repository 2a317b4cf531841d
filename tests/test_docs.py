"""The documentation: the site builds from docs/ in strict mode (a broken link or a missing
reference fails it), its generated problem-file reference lists every settings section,
and the README stays a first hour's read."""

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MKDOCS = Path(sys.executable).with_name("mkdocs")


def _build(root: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(MKDOCS), "build", "--strict", "-d", str(site)],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=600,
        env={"NO_MKDOCS_2_WARNING": "1", "PATH": str(MKDOCS.parent)},
    )


def test_the_docs_site_builds_strictly_with_its_generated_reference(tmp_path):
    from mmopt.problem import SETTINGS_SECTIONS

    proc = _build(ROOT, tmp_path / "site")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    reference = (tmp_path / "site" / "problem_file_reference" / "index.html").read_text()
    for section in SETTINGS_SECTIONS:
        assert f"[{section}]" in reference, section
    assert "r_lg" in reference and "w_progress" in reference  # a band's key, an [mpc] key
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    assert "load_problem" in api and "run_sweep" in api


def test_a_broken_link_fails_the_strict_build(tmp_path):
    # the positive control: the same site with one link to a page that does not exist
    copy = tmp_path / "repo"
    copy.mkdir()
    shutil.copytree(ROOT / "docs", copy / "docs")
    shutil.copy(ROOT / "mkdocs.yml", copy / "mkdocs.yml")
    shutil.copytree(ROOT / "mmopt", copy / "mmopt")
    index = copy / "docs" / "index.md"
    index.write_text(index.read_text() + "\nSee [nowhere](no_such_page.md).\n")
    proc = _build(copy, tmp_path / "site")
    assert proc.returncode != 0
    assert "no_such_page.md" in proc.stdout + proc.stderr


def test_the_readme_is_at_most_200_lines():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200, len(lines)
