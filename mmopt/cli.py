"""The ``mmopt`` command: parse, call, report. No logic of its own.

Bad input (an invalid problem file, a bad parameter) exits with code 2 and one line on
standard error, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from mmopt.bench import markdown, run_benchmarks
from mmopt.control.factory import CONTROLLERS
from mmopt.crosscheck import crosscheck
from mmopt.errors import ConfigError, MmoptError, one_line_warnings, printable, warning_prefix
from mmopt.experiment import run_problem, stream_problem, time_optimal_report
from mmopt.parallel import check_scheduler
from mmopt.problem import load_problem
from mmopt.robot_report import write_robot
from mmopt.sweep import load_sweep, run_sweep
from mmopt.sweep.store import done_cases
from mmopt.verify.bounds import replay as replay_bounds
from mmopt.verify.budgets import Budgets, check_count
from mmopt.verify.mpc_loop import MPC_BUDGET, MPC_SEEDS
from mmopt.verify.qp_loop import REPLAY_HORIZON as QP_HORIZON
from mmopt.verify.qp_loop import REPLAY_WINDOW as QP_WINDOW
from mmopt.verify.qp_loop import SWEEP_CELLS as QP_SWEEP_CELLS
from mmopt.verify.qp_loop import replay as replay_qp
from mmopt.verify.rollouts import LOOPS
from mmopt.verify.trap import HORIZON as TRAP_HORIZON
from mmopt.verify.trap import replay as replay_trap

#: Where the commands write by default: a scratch folder that git ignores. Only
#: ``mmopt reproduce`` (or an explicit ``--out results/...``) writes the canonical results/.
RUNS = Path("runs")
RESULTS = Path("results")


def _out(given: str | None, default: Path) -> Path:
    """The output folder, made now: one that cannot be a folder is refused before any work."""
    out = Path(given) if given else default
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise ConfigError(
            "--out", str(out), "a folder (a file of that name is in the way)"
        ) from None
    except OSError as err:
        raise ConfigError(
            "--out", str(out), f"a folder that can be made ({err.strerror})"
        ) from None
    return out


def _bench(args: argparse.Namespace) -> int:
    out = _out(args.out, RUNS / "bench")
    report = run_benchmarks(out, quick=args.quick, only=args.only, progress=not args.quiet)
    if not args.quiet:
        print(markdown(report))
    print(f"wrote {out / 'bench.json'} and {out / 'bench.md'}")
    return 0


def _run(args: argparse.Namespace) -> int:
    problem = load_problem(args.problem)
    out = _out(args.out, RUNS / problem.name / args.controller)
    if args.stream:
        if args.animate or args.replay3d:
            raise ConfigError("--stream", True, "a run without --animate or --replay3d")
        streamed = stream_problem(problem, out, args.controller, progress=not args.quiet)
        m = streamed.metrics
    else:
        m = run_problem(
            problem,
            out,
            controller=args.controller,
            progress=not args.quiet,
            animate=args.animate,
            replay3d=args.replay3d,
        ).metrics
    peak = m.error_spectrum_peak_hz
    print(
        f"{problem.name}: completed {m.completed} at t = {m.t_final:.1f} s; "
        f"max tracking error {100 * m.max_tracking_error:.2f} cm; error spectrum peak "
        + (
            f"{peak:.2f} Hz"
            if peak is not None
            else "n/a ("
            + ("a streamed run keeps no whole signal" if args.stream else "too few samples")
            + ")"
        )
    )
    solver = "the MPC's horizon QP" if args.controller == "mpc" else "the QP solver"
    if m.solver_failures:
        print(f"{solver} failed on {m.solver_failures} of {m.solver_calls} ticks")
    for broken in _broken(m, problem):
        print(f"{problem.name}: warning: {broken}")
    extra = (", animation.gif" if args.animate else "") + (
        ", replay3d.html" if args.replay3d else ""
    )
    what = "trace.parquet, streamed; metrics.json" if args.stream else "trace.parquet, metrics.json"
    print(f"wrote {out}/ ({what}{'' if args.stream else ', figures'}{extra})")
    if m.solver_calls and m.solver_failures == m.solver_calls:
        print(f"mmopt run: {solver} failed on every tick ({m.solver_calls})", file=sys.stderr)
        return 1
    return 0


def _crosscheck(args: argparse.Namespace) -> int:
    problem = load_problem(args.problem)
    out = _out(args.out, RUNS / problem.name / "crosscheck")
    crosscheck(problem, out, progress=not args.quiet)
    print((out / "crosscheck.md").read_text(encoding="utf-8"))
    print(f"wrote {out}/ (crosscheck.md, crosscheck.json, figures, each controller's run)")
    return 0


def _verify(args: argparse.Namespace) -> int:
    from mmopt.verify.report import verify

    for f in fields(Budgets):  # the counts the command line gives (its flags' names)
        if hasattr(args, f.name):
            check_count(f.name, getattr(args, f.name), f"--{f.name.replace('_', '-')}")
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", args.workers, "a count >= 1")
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    problem = load_problem(args.problem)
    out = _out(args.out, RUNS / problem.name / "verify")
    report = verify(
        problem,
        out,
        seeds=args.seeds,
        budget=args.budget,
        trap_budget=args.trap_budget,
        bound_budget=args.bound_budget,
        qp_budget=args.qp_budget,
        qp_sweep_cells=args.qp_sweep_cells,
        mpc_budget=args.mpc_budget,
        shooting_budget=args.shooting_budget,
        region_samples=args.region_samples,
        progress=not args.quiet,
        workers=args.workers,
        scheduler=args.scheduler,
        confirm=args.yes,
    )
    if not args.quiet:
        print((out / "verification.md").read_text(encoding="utf-8"))
    print(f"wrote {out}/ (verification.md, verification.html, verification.json)")
    violated = report.violated()
    if args.fail_on == "violated" and violated:
        print(f"violated: {', '.join(violated)}", file=sys.stderr)
        return 1
    return 0


def _replay(args: argparse.Namespace) -> int:
    import numpy as np

    from mmopt.verify.deadlock import REPLAY_HORIZON, replay

    if args.horizon is not None and not args.horizon > 0:
        raise ConfigError("--horizon", args.horizon, "a positive number of seconds")
    problem = load_problem(args.problem)
    if args.set:
        import tomllib

        settings = {}
        for item in args.set:
            field, sep, text = item.partition("=")
            if not sep:
                raise ConfigError("--set", item, "FIELD=VALUE, e.g. gains.v_max=0.2")
            try:
                value = tomllib.loads(f"v = {text}")["v"]
            except (tomllib.TOMLDecodeError, ValueError, RecursionError):
                raise ConfigError(
                    f"--set {field}", text, "a TOML value (a number or [x, y])"
                ) from None
            settings[field.strip()] = value
        problem = problem.with_fields(settings)

    # the replayed state validated as a problem file's [start] is (finite, in range, not
    # inside an obstacle); the replays start there themselves
    start = {"start.base": list(args.base), "start.s": args.s}
    if args.gripper is not None:
        start["start.gripper"] = list(args.gripper)
    problem.with_fields(start)
    if args.horizon is not None and args.horizon < TRAP_HORIZON:
        raise ConfigError(
            "--horizon",
            args.horizon,
            f"at least {TRAP_HORIZON:g} s, the trap's horizon (a shorter replay gives no verdict)",
        )
    loop = LOOPS[args.loop]
    gripper = None if args.gripper is None else np.array(args.gripper)
    if args.bounds:
        margins = replay_bounds(problem, loop, args.s, np.array(args.base), gripper)
        shown = ", ".join(
            f"{k} {'n/a' if v is None else format(v, '.3g')}" for k, v in margins.items()
        )
        print(f"margins over the bound searches' horizon at {loop.title} (< 0: broken): {shown}")
        return 0
    if gripper is not None:
        raise ConfigError("--gripper", args.gripper, "--bounds with it (a bound replay)")
    if args.controller in ("qp", "mpc"):
        rep = replay_qp(problem, args.s, np.array(args.base), args.controller)
        name = args.controller.upper()
        verdict = f"a deadlock of the {name} loop" if rep.confirmed else "no deadlock"
        print(
            f"over {QP_HORIZON:g} s with the {name} controller: the reference advanced "
            f"{rep.progress_in_window:.3g} m in the last {QP_WINDOW:g} s, the base moved "
            f"{rep.base_motion:.3g} m, "
            f"{rep.solver_failures} solver failures: {verdict}"
        )
        return 0
    if args.horizon is None:
        rep = replay(problem, np.array(args.base), args.s, whole=True)
        verdict = "a deadlock" if rep.confirmed else "no deadlock"
        horizon = REPLAY_HORIZON
    else:
        rep = replay_trap(problem, loop, args.s, np.array(args.base), args.horizon)
        verdict = "a trap" if rep.confirmed else "no trap"
        verdict += f" (longest stall {rep.longest_stall:.1f} s)"
        horizon = args.horizon
    where = "ideal rates" if args.horizon is None else loop.title
    print(
        f"over {horizon:g} s at {where}: the reference advanced {rep.progress:.3g}, the "
        f"base moved {rep.base_motion:.3g} m: {verdict}"
    )
    return 0


def _broken(m: Any, problem: Any) -> list[str]:
    """What a run broke of the bands and the obstacles' R_L (its metrics say by how much)."""
    out = []
    if m.bound14_margin is not None and m.bound14_margin < 0:
        out.append(f"the bands broken: eq. (14) margin {m.bound14_margin:.3g} m (bound14_margin)")
    clearance = m.min_obstacle_clearance
    if clearance is not None and clearance < problem.field.r_l:
        out.append(f"R_L entered: clearance {clearance:.3g} m < R_L {problem.field.r_l:g} m")
    if m.thm21_margin is not None and m.thm21_margin < 0:
        out.append(f"Theorem 2.1 broken: margin {m.thm21_margin:.3g} m/s (thm21_margin)")
    return out


def _robot(args: argparse.Namespace) -> int:
    problem = load_problem(args.problem)
    out = _out(args.out, RUNS / problem.name / "robot")
    summary, written = write_robot(problem, out)
    print("\n".join(summary.lines()))
    print(f"wrote {out}/ ({', '.join(p.name for p in written)})")
    return 0


def _timeopt(args: argparse.Namespace) -> int:
    problem = load_problem(args.problem)
    out = _out(args.out, RUNS / problem.name / "timeopt")
    run = run_problem(problem, None, figures=False, progress=not args.quiet)
    time_optimal_report(run, out, progress=not args.quiet)
    print((out / "timeopt.md").read_text(encoding="utf-8"))
    print(f"wrote {out}/ (timeopt.md, timeopt.json, timeopt.png)")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    sweep = load_sweep(args.sweep)
    out = Path(args.out) if args.out else RUNS / "sweeps" / sweep.name  # run_sweep checks it
    before = done_cases(out) if out.is_dir() else set()
    frame = run_sweep(
        sweep,
        out,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=not args.quiet,
        confirm=args.yes,
    )
    ok = frame["status"] == "ok"
    reused = len(before & set(range(len(sweep))))
    print(
        f"{sweep.name}: {len(frame)} cases: {len(frame) - reused} ran, {reused} reused from "
        f"an earlier run; {int(ok.sum())} ok, {int((~ok).sum())} failed; "
        f"results in {out}/ (cases/*.parquet, summary.md)"
    )
    if not ok.all():
        errors = frame.loc[~ok, "error"].value_counts()
        print(f"the most frequent error ({errors.iloc[0]} cases): {errors.index[0]}")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from mmopt.reproduce import reproduce

    summary = reproduce(
        Path(args.problems),
        Path(args.out),
        progress=not args.quiet,
        workers=args.workers,
        scheduler=args.scheduler,
    )
    print(summary.read_text(encoding="utf-8"))
    print(f"wrote {summary}")
    return 0


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("mmopt")
    except metadata.PackageNotFoundError:  # run from a source tree not installed
        return "(not installed)"


#: The subcommands' parsers, each added by its ``_add_<command>``.
Commands = argparse._SubParsersAction  # (argparse exports no public name for it)


def _add_run(sub: Commands) -> None:
    """The ``mmopt run`` command's arguments."""
    run = sub.add_parser("run", help="simulate a problem file, write trace, metrics and figures")
    run.add_argument("problem", help="a problem file (TOML)")
    run.add_argument(
        "--controller",
        default="reactive",
        choices=CONTROLLERS,
        help="reactive (default), qp or mpc",
    )
    run.add_argument("--out", help="output folder (default runs/<problem>/<controller>)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--animate", action="store_true", help="also write animation.gif")
    run.add_argument(
        "--stream",
        action="store_true",
        help="write the trace to disk as the run goes (a run too long for memory; no figures)",
    )
    run.add_argument(
        "--replay3d",
        action="store_true",
        help="also write replay3d.html, the run in 3D in the browser (the replay extra)",
    )
    run.set_defaults(func=_run)


def _add_crosscheck(sub: Commands) -> None:
    """The ``mmopt crosscheck`` command's arguments."""
    cross = sub.add_parser(
        "crosscheck", help="the reactive, QP and MPC controllers on a problem, compared"
    )
    cross.add_argument("problem", help="a problem file (TOML)")
    cross.add_argument("--out", help="output folder (default runs/<problem>/crosscheck)")
    cross.add_argument("--quiet", action="store_true", help="no progress bars")
    cross.set_defaults(func=_crosscheck)


def _add_verify(sub: Commands) -> None:
    """The ``mmopt verify`` command's arguments."""
    ver = sub.add_parser("verify", help="search for deadlocks, check feasibility, write a report")
    ver.add_argument("problem", help="a problem file (TOML)")
    ver.add_argument("--out", help="output folder (default runs/<problem>/verify)")
    ver.add_argument("--seeds", type=int, default=10, help="seeds of every search (default 10)")
    ver.add_argument("--budget", type=int, default=4000, help="evaluations per seed (default 4000)")
    ver.add_argument(
        "--trap-budget", type=int, default=3000, help="rollouts per seed (default 3000)"
    )
    ver.add_argument(
        "--bound-budget", type=int, default=2000, help="rollouts per seed (default 2000)"
    )
    ver.add_argument(
        "--qp-budget",
        type=int,
        default=32,
        help="QP-loop search rollouts per seed, at most 10 seeds (default 32)",
    )
    ver.add_argument(
        "--mpc-budget",
        type=int,
        default=MPC_BUDGET,
        help=f"MPC-loop trap-search and bound rollouts per seed, at most {MPC_SEEDS} seeds "
        f"(default {MPC_BUDGET})",
    )
    ver.add_argument(
        "--qp-sweep-cells",
        type=int,
        default=QP_SWEEP_CELLS,
        help="QP-loop rollouts per seed from distinct cells of the state space "
        f"(default {QP_SWEEP_CELLS})",
    )
    ver.add_argument(
        "--shooting-budget",
        type=int,
        default=1000,
        help="multiple shooting's rollout-equivalents per seed: its constraint and "
        "Jacobian evaluations over the horizon, and a rollout per start (default 1000)",
    )
    ver.add_argument(
        "--region-samples",
        type=int,
        default=1000,
        help="values of s at which the region enumeration is exact (default 1000)",
    )
    ver.add_argument(
        "--workers", type=int, help="local processes for the searches (default: the cores)"
    )
    ver.add_argument(
        "--scheduler", metavar="ADDRESS", help="run the searches on this Dask scheduler"
    )
    ver.add_argument(
        "--yes", action="store_true", help="start even if the work is estimated above an hour"
    )
    ver.add_argument("--quiet", action="store_true", help="no progress bar, no report printed")
    ver.add_argument(
        "--fail-on",
        choices=("violated", "never"),
        default="never",
        help="exit 1 when a verdict is violated (for CI), or never (default)",
    )
    ver.set_defaults(func=_verify)


def _add_replay(sub: Commands) -> None:
    """The ``mmopt replay`` command's arguments."""
    rpl = sub.add_parser("replay", help="replay a state in the simulator (verification reports)")
    rpl.add_argument("problem", help="a problem file (TOML)")
    rpl.add_argument("--base", type=float, nargs=2, required=True, metavar=("X", "Y"))
    rpl.add_argument("--s", type=float, required=True, help="the path parameter")
    rpl.add_argument("--horizon", type=float, help="replay as a trap over this horizon [s]")
    rpl.add_argument(
        "--loop",
        default="ideal_rates",
        choices=("paper_rates", "ideal_rates"),
        help="the loop of a trap or bound replay: the problem's own rates, or ideal rates "
        "(the default)",
    )
    rpl.add_argument(
        "--gripper",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="the gripper's start [m] (a bound replay; default: on the desired point)",
    )
    rpl.add_argument(
        "--controller",
        default="reactive",
        choices=CONTROLLERS,
        help="qp, mpc: the QP or the MPC controller's loop",
    )
    rpl.add_argument(
        "--bounds", action="store_true", help="replay as a bound search does: print the margins"
    )
    rpl.add_argument(
        "--set",
        action="append",
        metavar="FIELD=VALUE",
        help="vary a parameter as [verify] ranges do (repeatable), e.g. gains.v_max=0.2",
    )
    rpl.add_argument(
        "--quiet", action="store_true", help="as on every command (a replay prints one line)"
    )
    rpl.set_defaults(func=_replay)


def _add_robot(sub: Commands) -> None:
    """The ``mmopt robot`` command's arguments."""
    rob = sub.add_parser(
        "robot", help="a problem's robot: joints, limits, reach, bands, a workspace figure"
    )
    rob.add_argument("problem", help="a problem file (TOML)")
    rob.add_argument("--out", help="output folder (default runs/<problem>/robot)")
    rob.add_argument("--quiet", action="store_true", help="(it shows no progress bars)")
    rob.set_defaults(func=_robot)


def _add_timeopt(sub: Commands) -> None:
    """The ``mmopt timeopt`` command's arguments."""
    top = sub.add_parser(
        "timeopt", help="time-optimal baselines (toppra) of a run, and the v0(s) option"
    )
    top.add_argument("problem", help="a problem file (TOML)")
    top.add_argument("--out", help="output folder (default runs/<problem>/timeopt)")
    top.add_argument("--quiet", action="store_true", help="no progress bars")
    top.set_defaults(func=_timeopt)


def _add_sweep(sub: Commands) -> None:
    """The ``mmopt sweep`` command's arguments."""
    swp = sub.add_parser("sweep", help="run a parameter sweep (resumable), write a Parquet table")
    swp.add_argument("sweep", help="a sweep file (TOML)")
    swp.add_argument("--out", help="output folder (default runs/sweeps/<name>)")
    swp.add_argument("--workers", type=int, help="local processes (default: the machine's cores)")
    swp.add_argument(
        "--scheduler", metavar="ADDRESS", help="run on this Dask scheduler (tcp://host:8786)"
    )
    swp.add_argument("--quiet", action="store_true", help="no progress bar")
    swp.add_argument(
        "--yes", action="store_true", help="start even if the work is estimated above an hour"
    )
    swp.set_defaults(func=_sweep)


def _add_reproduce(sub: Commands) -> None:
    """The ``mmopt reproduce`` command's arguments."""
    rep = sub.add_parser("reproduce", help="regenerate the canonical results/ from problems/")
    rep.add_argument("--problems", default="problems", help="folder of problem files")
    rep.add_argument("--out", default=str(RESULTS), help="results folder (default results)")
    rep.add_argument("--quiet", action="store_true", help="no progress bars")
    rep.add_argument(
        "--workers",
        type=int,
        default=max(1, min(2, os.cpu_count() or 1)),
        help="problems reproduced at once, in local processes (default: 2, or 1 on one core)",
    )
    rep.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="reproduce the problems and sweeps on this Dask scheduler (tcp://host:8786); "
        "its workers write into --out, which they must share",
    )
    rep.set_defaults(func=_reproduce)


def _add_bench(sub: Commands) -> None:
    """The ``mmopt bench`` command's arguments."""
    bench = sub.add_parser("bench", help="run the speed benchmarks, write runs/bench/")
    bench.add_argument("--out", help="output folder (default runs/bench)")
    bench.add_argument(
        "--quick", action="store_true", help="small sizes, to check the benchmarks run"
    )
    bench.add_argument("--only", nargs="+", metavar="NAME", help="run only these benchmarks")
    bench.add_argument("--quiet", action="store_true", help="no progress bar, no table printed")
    bench.set_defaults(func=_bench)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mmopt",
        description="Reactive mobile manipulation: run, verify and compare the paper's controller.",
    )
    parser.add_argument("--version", action="version", version=f"mmopt {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (
        _add_run,
        _add_crosscheck,
        _add_verify,
        _add_replay,
        _add_robot,
        _add_timeopt,
        _add_sweep,
        _add_reproduce,
        _add_bench,
    ):
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    prefix = warning_prefix()
    shown = one_line_warnings(f"mmopt {args.command}")
    try:
        return int(args.func(args))
    except MmoptError as err:
        print(f"mmopt {args.command}: {printable(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mmopt {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as err:  # a write that failed: read-only, disk full, no such folder
        where = f"{err.filename}: " if err.filename else ""
        reason = err.strerror or str(err)
        print(f"mmopt {args.command}: {printable(where + reason)}", file=sys.stderr)
        return 2
    finally:
        one_line_warnings(prefix)
        warnings.showwarning = shown


if __name__ == "__main__":
    sys.exit(main())
