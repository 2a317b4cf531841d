"""The controllers by name: what ``--controller`` and a sweep's ``[run] controller`` choose."""

from __future__ import annotations

from mmopt.control.base import Controller
from mmopt.control.mpc import MPCController
from mmopt.control.qp import QPController
from mmopt.control.reactive import ReactiveController
from mmopt.errors import ConfigError
from mmopt.problem import Problem

#: The controllers' names.
CONTROLLERS: tuple[str, ...] = ("reactive", "qp", "mpc")


def make_controller(problem: Problem, name: str) -> Controller:
    """The controller called ``name`` (``"reactive"``, ``"qp"`` or ``"mpc"``) for
    ``problem``."""
    if name == "reactive":
        return ReactiveController(problem)
    if name == "qp":
        return QPController(problem)
    if name == "mpc":
        return MPCController(problem)
    raise ConfigError("controller", name, " or ".join(map(repr, CONTROLLERS)))
