"""dmpc: distributed model predictive control for teams of cooperating robots.

>>> import dmpc
>>> from dmpc import graphs, models
>>> mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=6, Hu=2)
>>> res = dmpc.simulate(mpc, graphs.periodic(graphs.thesis_ch3_switching()), [[50], [-35], [60], [-200]], steps=200)
"""

from __future__ import annotations

from . import graphs, models
from .agent import Agent, StepRecord
from .bus import Channel, InProcessBus
from .errors import (
    DimensionError,
    DMPCError,
    DMPCWarning,
    GainConditionWarning,
    GraphError,
    InfeasibleBoundsError,
    NoSpanningTreeWarning,
    ParameterError,
    SolverFailure,
)
from .messages import LEADER, StateMessage
from .models import LinearModel
from .mpc import CondensedMPC, MPCWorkspace, SolveInfo
from .results import SimulationResult, load
from .scheduler import simulate

__version__ = "0.1.0"

__all__ = [
    "LEADER",
    "Agent",
    "Channel",
    "CondensedMPC",
    "DMPCError",
    "DMPCWarning",
    "DimensionError",
    "GainConditionWarning",
    "GraphError",
    "InProcessBus",
    "InfeasibleBoundsError",
    "LinearModel",
    "MPCWorkspace",
    "NoSpanningTreeWarning",
    "ParameterError",
    "SimulationResult",
    "SolveInfo",
    "SolverFailure",
    "StateMessage",
    "StepRecord",
    "graphs",
    "load",
    "models",
    "simulate",
]
