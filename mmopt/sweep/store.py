"""A sweep's results directory: its lock, its manifest and its chunk files.

One directory holds one sweep's results::

    manifest.json                      what sweep this is (its digest: base problem, axes, engine)
    cases/cases-000000-000011.parquet  one file per finished chunk, one row per case
    .lock                              held (``flock``) by the one run writing here

``pd.read_parquet(folder / "cases")`` reads every case (the summary files sit beside
``cases/``, not in it). Chunk files an earlier mmopt wrote beside the manifest are moved
into ``cases/`` when a run opens the directory, and read where they are until then.

Chunk files are written aside and renamed, so a killed run leaves whole files or none. A
run holds the lock for as long as it writes; a second run into the same directory is
refused, naming the holder's process id. The lock is the operating system's, so it is
released by a process that dies, however it dies.

A chunk file is results only if it can be read, carries this sweep's digest, and holds
this sweep's cases: case numbers of the sweep, each once, spanning what its name says, as
many as its metadata counts, none an executor's failure (:data:`EXECUTOR_FAILURES`).
When a run opens the directory (:func:`prepare`, under the lock) every other file is moved
aside, beside ``cases/`` and out of a reader's way, with one warning line, and its cases
are run again: ``*.parquet.damaged`` (unreadable), ``*.parquet.foreign`` (another sweep's
digest, or cases that are not this sweep's), ``*.parquet.failed`` (rows of an executor's
failure, as an earlier mmopt wrote them), ``*.parquet.duplicate`` (cases another chunk
file holds: the file named for its own cases is kept, then the newest). So
``pd.read_parquet(folder / "cases")`` reads each case once. A move never replaces a file:
a name taken gets a number (``.1``, ``.2``, ...). Between runs, :func:`read_results` and
:func:`done_cases` count only what a run would keep. A manifest that cannot be read is
rewritten if every chunk file carries this sweep's digest, and refused otherwise.
"""

from __future__ import annotations

import contextlib
import json
import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd

from mmopt.errors import ConfigError, SweepLocked
from mmopt.io import write_text, written
from mmopt.sweep.spec import Sweep

MANIFEST = "manifest.json"
LOCK = ".lock"
CHUNKS = "cases-*.parquet"
CASES = "cases"
DAMAGED = ".damaged"


def chunk_files(out: Path) -> list[Path]:
    """The chunk files of the sweep directory ``out`` (those of ``cases/``, and any an
    earlier mmopt left beside the manifest)."""
    out = Path(out)
    return sorted((out / CASES).glob(CHUNKS)) + sorted(out.glob(CHUNKS))


def _free(path: Path) -> Path:
    """``path``, or where it is taken ``path.1``, ``path.2``, ...: a name no file has."""
    k, free = 0, path
    while free.exists():
        k += 1
        free = path.with_name(f"{path.name}.{k}")
    return free


def _move_aside(f: Path, suffix: str, why: str) -> Path:
    """Move chunk file ``f`` beside ``cases/`` as ``<name><suffix>`` (never over a file),
    with one warning line saying ``why`` and that its cases will be run again."""
    beside = f.parent if (f.parent / MANIFEST).exists() else f.parent.parent
    aside = _free(beside / (f.name + suffix))
    os.rename(f, aside)
    warnings.warn(f"{f}: {why}; moved to {aside.name}, its cases will be run again", stacklevel=4)
    return aside


def _move_into_cases(out: Path) -> None:
    """Chunk files beside the manifest (an earlier mmopt's layout) moved into ``cases/``;
    one whose name is taken there is stale beside a newer file, and moved aside instead."""
    legacy = sorted(out.glob(CHUNKS))
    if legacy:
        (out / CASES).mkdir(exist_ok=True)
        for f in legacy:
            if (out / CASES / f.name).exists():
                _move_aside(f, ".stale", f"an earlier layout's chunk, beside {CASES}/{f.name}")
            else:
                os.rename(f, out / CASES / f.name)


@contextlib.contextmanager
def locked(out: Path) -> Iterator[None]:
    """Hold ``out``'s lock for the duration; :class:`SweepLocked` if another run holds it."""
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            import fcntl
        except ImportError:  # not POSIX: the lock is advisory only
            fcntl = None  # type: ignore[assignment]
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
                raise SweepLocked(out, holder) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the flock


# ----------------------------------------------------------------------------- manifest
def _manifest_record(sweep: Sweep) -> dict[str, Any]:
    return {
        "name": sweep.name,
        "digest": sweep.digest(),
        "cases": len(sweep),
        "axes": {a.field: len(a.values) for a in sweep.axes},
        "source": sweep.source,
        "base": sweep.base_source,
        "engine": sweep.engine,
        "controller": sweep.controller,
    }


def _chunk_info(file: Path) -> dict[str, Any]:
    """The mmopt metadata a chunk file carries (empty if none can be read)."""
    import pyarrow.parquet as pq

    try:
        meta = pq.read_schema(file).metadata or {}
        info = json.loads(meta.get(b"mmopt", b"{}"))
        return info if isinstance(info, dict) else {}
    except Exception:
        return {}


def _chunk_digest(file: Path) -> str | None:
    return _chunk_info(file).get("digest")


def prepare(sweep: Sweep, out: Path) -> set[int]:
    """Make ``out`` this sweep's directory (or check that it is), its chunk files vetted
    (module docstring); the cases they hold results for (:func:`done_cases`'s, from the
    same reading).

    Raises:
        ConfigError: if ``out`` holds another sweep's results, or a manifest that cannot be
            read beside chunk files that do not show whose they are.
    """
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / MANIFEST
    record = _manifest_record(sweep)
    _move_into_cases(out)
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text(encoding="utf-8"))
            if not isinstance(old, dict):
                raise ValueError(f"a JSON {type(old).__name__}, not an object")
        except (ValueError, UnicodeDecodeError) as err:
            chunks = chunk_files(out)
            if any(_chunk_digest(f) != record["digest"] for f in chunks):
                raise ConfigError(
                    "out",
                    str(out),
                    f"a sweep directory whose {MANIFEST} can be read (it cannot: {err}; "
                    "its chunk files do not all carry this sweep's digest, so which sweep "
                    "they belong to is unknown: remove the directory or choose another --out)",
                ) from None
            warnings.warn(
                f"{manifest}: could not be read ({err}); rewritten, since every chunk file "
                f"there carries this sweep's digest {record['digest']}",
                stacklevel=3,
            )
            old = record
        if old.get("digest") != record["digest"]:
            raise ConfigError(
                "out",
                str(out),
                f"a directory of sweep {sweep.name!r} with digest {record['digest']} (it holds "
                f"{old.get('name')!r}, digest {old.get('digest')}: the sweep file or its base "
                "problem changed; remove the directory or choose another --out)",
            )
    write_text(manifest, json.dumps(record, indent=2) + "\n")
    kept = _vet(out, record["digest"], len(sweep), move=True)  # (no executor failure rows)
    return {int(c) for frame in kept for c in frame["case"]}


def _span(name: str) -> tuple[int, int] | None:
    """The first and last case a chunk file's name says it holds."""
    parts = name.removesuffix(".parquet").split("-")
    try:
        return int(parts[1]), int(parts[2])
    except (IndexError, ValueError):
        return None


def _fault(f: Path, frame: pd.DataFrame, digest: str, n_cases: int) -> tuple[str, str] | None:
    """Why readable chunk file ``f`` (its table ``frame``) is not this sweep's results, as
    ``(suffix, reason)``; None if it is."""
    info = _chunk_info(f)
    if info.get("digest") != digest:
        return ".foreign", f"carries digest {info.get('digest')}, not this sweep's {digest}"
    cases = frame["case"]
    span = _span(f.name)
    if not pd.api.types.is_integer_dtype(cases) or span is None:
        return ".foreign", "its case numbers are not this sweep's"
    if not cases.between(0, n_cases - 1).all() or cases.duplicated().any():
        return ".foreign", f"its case numbers are not this sweep's ({n_cases} cases, each once)"
    if (int(cases.min()), int(cases.max())) != span or info.get("cases", len(cases)) != len(cases):
        return ".foreign", "its case numbers are not the ones its name and metadata give"
    if _executor_failure(frame).any():
        return ".failed", "rows of an executor's failure, not results"
    return None


def _vet(out: Path, digest: str, n_cases: int, move: bool) -> list[pd.DataFrame]:
    """The tables of ``out``'s chunk files that are this sweep's results (module
    docstring), each case in one; with ``move``, every other file moved aside."""
    kept: list[tuple[Path, pd.DataFrame]] = []
    for f in chunk_files(out):
        if f.parent == out and (out / CASES / f.name).exists():
            continue  # stale beside a newer file (:func:`_move_into_cases` moves it aside)
        frame = _read(f, move)
        if frame is None:
            continue
        fault = _fault(f, frame, digest, n_cases)
        if fault is not None:
            if move:
                _move_aside(f, *fault)
            continue
        kept.append((f, frame))

    def preference(item: tuple[Path, pd.DataFrame]) -> tuple:
        f, frame = item
        named = f.name == chunk_name(sorted(frame["case"].tolist()))
        return (not named, -f.stat().st_mtime_ns, f.name)

    held: set[int] = set()
    out_frames = []
    for f, frame in sorted(kept, key=preference):
        cases = set(frame["case"].tolist())
        if cases & held:
            if move:
                _move_aside(f, ".duplicate", "it holds cases another chunk file holds")
            continue
        held |= cases
        out_frames.append(frame)
    return out_frames


def _this_sweep(out: Path) -> tuple[str, int] | None:
    """The digest and case count ``out``'s manifest records (None: none readable)."""
    try:
        old = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
        return str(old["digest"]), int(old["cases"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


# -------------------------------------------------------------------------------- chunks
def chunk_name(cases: list[int]) -> str:
    return f"cases-{cases[0]:06d}-{cases[-1]:06d}.parquet"


def write_chunk(
    out: Path, sweep: Sweep, cases: list[int], frame: pd.DataFrame, seconds: float
) -> None:
    """Write one finished chunk atomically (aside, then renamed)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    info = {"cases": len(cases), "seconds": seconds, "digest": sweep.digest()}
    meta[b"mmopt"] = json.dumps(info).encode()
    (out / CASES).mkdir(parents=True, exist_ok=True)
    final = out / CASES / chunk_name(cases)
    with written(final) as part:  # (hidden: a reader of cases/ skips it)
        pq.write_table(table.replace_schema_metadata(meta), part)


def _read(f: Path, move: bool = True) -> pd.DataFrame | None:
    """A chunk file's table; None if it cannot be read (with ``move``, moved aside)."""
    try:
        frame = pd.read_parquet(f)
        if "case" not in frame.columns:
            raise ValueError("it has no 'case' column")
    except Exception as err:
        if move:
            _move_aside(f, DAMAGED, f"could not be read ({type(err).__name__}: {err})")
        return None
    return frame


def _readable(files: list[Path]) -> Iterator[pd.DataFrame]:
    """The chunk files' tables; a file that cannot be read is moved aside, with a warning."""
    for f in files:
        if (frame := _read(f)) is not None:
            yield frame


def _results(out: Path) -> list[pd.DataFrame]:
    """The tables a run would keep (:func:`_vet`, nothing moved) where ``out``'s manifest
    says whose they are; else every readable chunk file's."""
    this = _this_sweep(out)
    if this is None:
        return list(_readable(chunk_files(out)))
    return _vet(out, *this, move=False)


#: How an executor's failure reads when an earlier mmopt recorded it as a case's error row
#: (it no longer does): such a row is not a result, and its case is run again.
EXECUTOR_FAILURES = ("BrokenProcessPool", "KilledWorker", "CommClosedError", "CancelledError")


def _executor_failure(frame: pd.DataFrame) -> pd.Series:
    """The rows that record an executor's failure, not the case's own."""
    if "status" not in frame or "error" not in frame:
        return pd.Series(False, index=frame.index)
    error = frame["error"].fillna("").astype(str)
    return (frame["status"] != "ok") & error.str.startswith(EXECUTOR_FAILURES)


def read_results(out: str | Path) -> pd.DataFrame:
    """Every case a sweep directory holds, once each, sorted by case number (a case's
    result before an executor's failure recorded for it)."""
    frames = _results(Path(out))
    if not frames:
        return pd.DataFrame()
    frame = pd.concat(frames, ignore_index=True)
    frame = frame.assign(_failed=_executor_failure(frame))
    frame = frame.sort_values(["case", "_failed"], kind="stable").drop_duplicates("case")
    return frame.drop(columns="_failed").reset_index(drop=True)


def done_cases(out: Path) -> set[int]:
    """The case numbers ``out``'s readable chunk files hold a result for (not counting a
    row that records an executor's failure: that case is run again)."""
    done: set[int] = set()
    for frame in _results(Path(out)):
        done |= set(frame.loc[~_executor_failure(frame), "case"].tolist())
    return done
