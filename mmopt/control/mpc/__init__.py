"""The model-predictive controller (``--controller mpc``): a horizon over the whole-body
velocities and the path's progress, one sparse QP a tick (:mod:`.horizon`), its first
stage executed (:mod:`.controller`)."""

from mmopt.control.mpc.controller import BaseModel, MPCController

__all__ = ["BaseModel", "MPCController"]
