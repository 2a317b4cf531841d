"""CasADi functions as machine code, compiled once and kept on disk.

CasADi evaluates a :class:`casadi.Function` on its virtual machine, one instruction at a
time. For the small functions a controller calls every tick (the QP controller's tick:
kinematics and QP, :mod:`mmopt.control.qp.compiled_tick`) that interpretation is most of
the call: the same function compiled from the C code CasADi generates for it runs several
times faster (``mmopt bench --only qp``). :func:`native` does that:

1. CasADi writes the function's C code (``casadi.CodeGenerator``);
2. the code's hash (with the compiler, its flags and CasADi's version) names a shared
   library in the cache folder (:func:`cache_dir`); if it is not there, the C compiler
   builds it (about 0.3 s for a tick's function), written under a temporary name and
   renamed into place, so processes compiling the same function at once do not collide;
3. ``casadi.external`` loads it: a Function with the same inputs and outputs, which
   CasADi's buffers, ``map`` and symbolic calls take as they take the original.

The loaded function has no derivatives (``casadi.external`` of plain C code): it is for
functions that are evaluated, not differentiated (a solver that needs a function's
gradients, IPOPT's on the verifier's shooting, takes CasADi's own ``jit`` option, which
keeps them).

A library is found again only for the very same code, so it never answers for a changed
function. The flags keep IEEE arithmetic as written (``-ffp-contract=off``: no fused
multiply-adds), so the compiled function gives the virtual machine's numbers to the bit
(the tests hold them side by side) and a run is the same run either way.

Where no library can be had (``MMOPT_NATIVE=0``, no C compiler, a failed compile) the
function is returned as it is, on the virtual machine, and the reason is logged once
(``logging`` channel ``mmopt.native``): slower, never wrong. A process compiles at most
:data:`COMPILE_LIMIT` new libraries (those found in the cache do not count): a function's
constants are part of its code, so a sweep of the QP controller over its parameters would
otherwise compile (and keep) two libraries a case, for ticks a compile does not repay in
one run.

Environment: ``MMOPT_NATIVE`` (``0`` turns compiling off), ``MMOPT_CACHE`` (the cache
folder; else ``$XDG_CACHE_HOME/mmopt``, else ``~/.cache/mmopt``), ``CC`` (the compiler;
else ``cc`` or ``gcc`` on the PATH).
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

#: The compiler's flags: optimised, IEEE arithmetic as written (module docstring).
FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")
#: The longest a compile may take [s] before it counts as failed.
COMPILE_TIMEOUT = 120.0
#: The most libraries one process compiles (module docstring); the cache's are not counted.
COMPILE_LIMIT = 8

_log = logging.getLogger("mmopt.native")
_said: set[str] = set()  # reasons already logged in this process
_loaded: dict[str, Any] = {}  # libraries loaded in this process, by their file
_compiles = 0  # libraries this process has compiled


def cache_dir() -> Path:
    """The folder of compiled libraries (module docstring), not created here."""
    root = os.environ.get("MMOPT_CACHE")
    if root:
        return Path(root) / "native"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "mmopt" / "native"


def compiler() -> str | None:
    """The C compiler :func:`native` uses (``CC``, else ``cc`` or ``gcc``), or None."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    return shutil.which("cc") or shutil.which("gcc")


def enabled() -> bool:
    """Whether :func:`native` compiles (``MMOPT_NATIVE`` is not ``0``)."""
    return os.environ.get("MMOPT_NATIVE", "1").strip().lower() not in ("0", "false", "no", "off")


class Library(NamedTuple):
    """Where a function's compiled library is (or would be) kept, the C code it is
    compiled from and the compiler."""

    path: Path
    source: str
    compiler: str


def library(fn: Any) -> Library | None:
    """Where :func:`native` keeps ``fn``'s library (whether or not it is there yet), or None
    where it would not compile (switched off, no compiler, no C code: the reason logged)."""
    if not enabled():
        return None
    cc = compiler()
    if cc is None:
        _say("no C compiler (set CC, or install cc/gcc): CasADi functions run uncompiled")
        return None
    import casadi as ca

    name = fn.name()
    try:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        gen.add(fn)
        source = gen.dump()
    except Exception as err:  # (a function CasADi cannot write as C)
        _say(f"{name}: no C code ({str(err).splitlines()[0]}): runs uncompiled")
        return None
    key = hashlib.sha256(
        "\0".join((source, cc, *FLAGS, ca.CasadiMeta.version())).encode()
    ).hexdigest()
    return Library(cache_dir() / f"{name}-{key[:20]}.so", source, cc)


def native(fn: Any) -> Any:
    """``fn`` (a :class:`casadi.Function` CasADi can generate C code for) as a compiled
    library loaded by ``casadi.external``, from the cache or compiled now; ``fn`` itself
    where that cannot be had (module docstring)."""
    lib = library(fn)
    if lib is None:
        return fn
    if not lib.path.exists():
        global _compiles
        if _compiles >= COMPILE_LIMIT:
            _say(f"{COMPILE_LIMIT} libraries compiled in this process: the rest run uncompiled")
            return fn
        _compiles += 1
        if not _compile(lib.compiler, lib.source, lib.path):
            return fn
    path = str(lib.path)
    if path not in _loaded:
        import casadi as ca

        try:
            _loaded[path] = ca.external(fn.name(), path)
        except RuntimeError as err:  # (a library that does not load here: another machine's)
            _say(f"{lib.path} does not load ({str(err).splitlines()[0]}): runs uncompiled")
            return fn
    return _loaded[path]


def _compile(cc: str, source: str, library: Path) -> bool:
    """Compile ``source`` into ``library`` (renamed into place when whole); False, and the
    reason logged, if it could not be done."""
    try:
        library.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=library.parent, prefix=".build-") as tmp:
            src, out = Path(tmp) / f"{library.stem}.c", Path(tmp) / library.name
            src.write_text(source)
            cmd = [cc, *FLAGS, str(src), "-o", str(out), "-lm"]
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=COMPILE_TIMEOUT)
            if done.returncode != 0:
                first = (done.stderr.strip().splitlines() or ["(no message)"])[0]
                _say(f"{cc} failed on {library.stem}.c: {first}: runs uncompiled")
                return False
            os.replace(out, library)
    except (OSError, subprocess.SubprocessError) as err:
        _say(f"could not compile into {library.parent}: {err}: runs uncompiled")
        return False
    return True


def _say(reason: str) -> None:
    if reason not in _said:
        _said.add(reason)
        _log.warning("mmopt.native: %s", reason)


def bind(fn: Any, n: int | None = None) -> tuple[Any, np.ndarray, np.ndarray, tuple]:
    """``fn`` (one vector in, one out; mapped over ``n`` cases if given) bound once to an
    input and an output array ((n, inputs) and (n, outputs): CasADi's column-major
    matrices are numpy's rows): ``(evaluate, arg, out, keep)``, ``keep`` the buffer and its
    owner, to be kept alive with them."""
    if n is None:
        arg, out = np.empty(fn.nnz_in(0)), np.empty(fn.nnz_out(0))
    else:
        arg, out = np.empty((n, fn.nnz_in(0))), np.empty((n, fn.nnz_out(0)))
        fn = fn.map(n)
    buffer, evaluate = fn.buffer()
    buffer.set_arg(0, arg.data)
    buffer.set_res(0, out.data)
    return evaluate, arg, out, (buffer, fn)


class Bindings:
    """Bindings (:func:`bind`) of compiled functions mapped over N cases, by a key and N,
    the oldest dropped past ``size``: a loop whose cases end one by one binds each new N
    once (about half a millisecond), and keeps at most ``size`` buffers, not one for every
    N it has passed through."""

    def __init__(self, size: int = 8) -> None:
        self.size = size
        self._bound: dict[tuple[Any, int], tuple] = {}

    def get(self, key: Any, fn: Callable[[], Any], n: int) -> tuple:
        """The binding of ``fn()`` (made only if not kept) mapped over ``n`` cases, under
        ``key``: :func:`bind`'s ``(evaluate, arg, out, keep)``."""
        bound = self._bound.get((key, n))
        if bound is None:
            if len(self._bound) >= self.size:
                self._bound.pop(next(iter(self._bound)))
            bound = self._bound[key, n] = bind(fn(), n)
        return bound

    def __len__(self) -> int:
        return len(self._bound)
