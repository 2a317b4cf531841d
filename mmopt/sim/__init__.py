"""The closed loop (one engine for runs, sweeps and the verifier), its trace and metrics."""

from mmopt.sim.arm import Arm, IdealArm
from mmopt.sim.engine import Schedule, Start, run
from mmopt.sim.loop import simulate
from mmopt.sim.trace import COLUMNS, Trace

__all__ = ["COLUMNS", "Arm", "IdealArm", "Schedule", "Start", "Trace", "run", "simulate"]
