"""The layers import one way: the import-linter contract in pyproject.toml holds, and no
import of mmopt's own modules is inside a cycle."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_the_layers_contract_holds():
    lint = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run(
        [str(lint), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 kept, 0 broken" in proc.stdout


#: Packages heavy enough to import only where used (docs/architecture.md).
HEAVY = {"casadi", "dask", "distributed", "matplotlib", "toppra"}


def _imports(tree: ast.Module, top_level: bool) -> list[tuple[str, int]]:
    """(module, line) of the imports at module level, or of those inside functions."""
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Import | ast.ImportFrom):
            continue
        if (node.col_offset == 0) != top_level:
            continue
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
            if node.module == "mmopt":
                names = [f"mmopt.{a.name}" for a in node.names]
        else:
            names = [a.name for a in node.names]  # type: ignore[union-attr]
        out += [(n, node.lineno) for n in names]
    return out


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_mmopt_modules_are_imported_inside_functions_only_when_they_are_heavy():
    files = {_module_name(p): p for p in (ROOT / "mmopt").rglob("*.py")}
    trees = {m: ast.parse(p.read_text(encoding="utf-8")) for m, p in files.items()}
    tops = {m: [n for n, _ in _imports(t, top_level=True)] for m, t in trees.items()}

    def resolve(name: str) -> str | None:
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    heavy: dict[str, bool] = {}

    def is_heavy(m: str, seen: frozenset[str] = frozenset()) -> bool:
        if m not in heavy:
            direct = any(n.split(".")[0] in HEAVY for n in tops[m])
            own = {r for n in tops[m] if n.startswith("mmopt") and (r := resolve(n))}
            heavy[m] = direct or any(is_heavy(r, seen | {m}) for r in own - seen - {m})
        return heavy[m]

    offenders = [
        f"{files[m].relative_to(ROOT)}:{line} imports {name} inside a function"
        for m, tree in trees.items()
        for name, line in _imports(tree, top_level=False)
        if name.startswith("mmopt") and (r := resolve(name)) and not is_heavy(r)
    ]
    assert not offenders, "\n".join(offenders)


#: The most lines a function of mmopt/ may take, its docstring included.
LONGEST = 80


def _long_functions(source: str, name: str) -> list[str]:
    """``name:function (lines)`` of each function in ``source`` longer than LONGEST."""
    return [
        f"{name}:{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno - node.lineno + 1 > LONGEST
    ]


def test_no_function_of_mmopt_is_longer_than_80_lines():
    long = [
        x
        for f in sorted((ROOT / "mmopt").rglob("*.py"))
        for x in _long_functions(f.read_text(encoding="utf-8"), str(f.relative_to(ROOT)))
    ]
    assert not long, long
    # the positive control: a function of 81 lines is caught, one of 80 is not
    body = "\n".join(f"    x{i} = {i}" for i in range(79))
    assert _long_functions(f"def f():\n{body}\n    return 0\n", "f") == ["f:f (81 lines)"]
    assert _long_functions(f"def f():\n{body}\n", "f") == []


def _mypy(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.slow
def test_the_type_checker_finds_no_error_in_mmopt():
    """mypy on ``mmopt/`` as pyproject.toml configures it: 0 errors."""
    proc = _mypy()
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.slow
def test_the_type_checker_catches_a_wrong_type(tmp_path):
    """Its positive control: the same configuration on a module that passes a string where
    mmopt's law takes a float fails, naming the argument."""
    bad = tmp_path / "wrong.py"
    bad.write_text("from mmopt.params import Gains\n\nGains(v_max='fast').gamma_continuous('65')\n")
    proc = _mypy(str(bad))
    assert proc.returncode == 1 and "arg-type" in proc.stdout, proc.stdout + proc.stderr
