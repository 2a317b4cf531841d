"""The exception tree of mmopt.

Everything mmopt raises on purpose derives from :class:`MmoptError`. Errors about what the
caller gave derive from the built-in the caller would catch for it as well
(:class:`ConfigError` and :class:`InputError` are ``ValueError`` s), so
``except ValueError`` keeps working for code that does not know mmopt.

Every one pickles with the arguments it was made with, so an error raised in a worker
process (a sweep's, ``mmopt reproduce``'s) reaches the parent as itself.
"""

from __future__ import annotations

import functools
from typing import Any


def printable(text: object) -> str:
    """``text`` with every control character (a newline, a carriage return, an escape
    sequence's ESC) written as its escape, so that a name taken from a file or the command
    line cannot forge a second line of a message or drive the terminal."""
    return "".join(
        c if c.isprintable() or c == " " else c.encode("unicode_escape").decode("ascii")
        for c in str(text)
    )


class MmoptError(Exception):
    """Base class of every exception mmopt raises on purpose."""

    _made_with: tuple[tuple[Any, ...], dict[str, Any]]

    def __new__(cls, *args: Any, **kwargs: Any) -> MmoptError:
        self = super().__new__(cls, *args)
        self._made_with = (args, kwargs)  # for pickling: the subclasses' own arguments
        return self

    def __reduce__(self) -> tuple[Any, ...]:
        args, kwargs = getattr(self, "_made_with", (self.args, {}))
        make = functools.partial(type(self), **kwargs) if kwargs else type(self)
        return (make, args)


class ConfigError(MmoptError, ValueError):
    """A parameter is invalid: names the field, the value given and what was expected.

    Attributes:
        field: Dotted name of the offending parameter, e.g. ``"bands.r_la"``.
        value: The value that was given.
        expected: What would have been accepted, in words.
    """

    def __init__(self, field: str, value: Any, expected: str) -> None:
        self.field = field
        self.value = value
        self.expected = expected
        super().__init__(self._message())

    def _message(self) -> str:
        return printable(f"{self.field} = {self.value!r}: expected {self.expected}")


class ProblemFileError(ConfigError):
    """A problem or sweep file is invalid; the message also names the file.

    Attributes:
        path: The file that was read.
    """

    def __init__(self, path: str, field: str, value: Any, expected: str) -> None:
        self.path = path
        super().__init__(field, value, expected)

    def _message(self) -> str:
        return f"{printable(self.path)}: {super()._message()}"


class InputError(MmoptError, ValueError):
    """An array handed to a law has the wrong shape or holds NaN or infinity.

    Attributes:
        argument: The name of the argument.
    """

    def __init__(self, argument: str, message: str) -> None:
        self.argument = argument
        super().__init__(f"{argument}: {message}")


class SolverFailed(MmoptError):
    """A QP solver failed, or its answer broke a constraint by more than allowed.

    Attributes:
        problem: The qpsolvers problem that was being solved.
        solution: The solver's answer (a qpsolvers Solution), or None.
        solver: The backend's name.
        status: What went wrong, in words (status, iteration count where known).
    """

    def __init__(self, problem: Any, solution: Any, solver: str, status: str) -> None:
        self.problem = problem
        self.solution = solution
        self.solver = solver
        self.status = status
        super().__init__(f"QP solver {solver!r} failed: {status}")


class SweepLocked(MmoptError):
    """Another run is writing to this sweep directory.

    Attributes:
        out: The directory.
        holder: What the lock file says of its holder (its process id), or ``""``.
    """

    def __init__(self, out: Any, holder: str) -> None:
        self.out, self.holder = out, holder
        who = f"process {holder}" if holder else "another process"
        super().__init__(
            f"{out}: {who} is running a sweep into this directory; wait for it to finish, "
            "or choose another --out"
        )


class SweepIncomplete(MmoptError):
    """The executor failed to run some of a sweep's chunks, however often they were tried.

    Nothing of those cases was recorded: run the sweep again to retry them.

    Attributes:
        out: The sweep's directory.
        missing: How many cases are not done.
        total: How many cases the sweep has.
        failure: The executor's last failure, in words.
    """

    def __init__(self, out: Any, missing: int, total: int, tries: int, failure: str) -> None:
        self.out, self.missing, self.total, self.failure = out, missing, total, failure
        super().__init__(
            f"{out}: {missing} of {total} cases not run: the executor failed on them "
            f"{tries} times ({failure}); nothing of theirs was recorded, run the sweep "
            "again to retry them"
        )


#: The prefix warnings are shown with, one line each (:func:`one_line_warnings`), or None.
_WARNING_PREFIX: list[str | None] = [None]


def one_line_warnings(prefix: str | None) -> Any:
    """Show warnings as ``PREFIX: warning: ...``, one line each, not Python's two (file,
    line, source); local workers started afterwards do the same (:mod:`mmopt.parallel`).
    None only forgets the prefix (restore ``warnings.showwarning`` with what this returned).
    Returns the previous ``warnings.showwarning``."""
    import sys
    import warnings

    previous = warnings.showwarning
    _WARNING_PREFIX[0] = prefix
    if prefix is None:
        return previous

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        print(f"{prefix}: warning: {printable(message)}", file=file or sys.stderr)

    warnings.showwarning = show
    return previous


def warning_prefix() -> str | None:
    """The prefix :func:`one_line_warnings` set (None: Python's own format)."""
    return _WARNING_PREFIX[0]
