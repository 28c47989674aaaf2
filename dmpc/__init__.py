"""dmpc: distributed model predictive control for teams of cooperating robots.

>>> import dmpc
>>> from dmpc import graphs, models
>>> mpc = dmpc.CondensedMPC(models.single_integrator(T=0.1), Hp=6, Hu=2)
>>> res = dmpc.simulate(mpc, graphs.periodic(graphs.thesis_ch3_switching()), [[50], [-35], [60], [-200]], steps=200)

The pieces: a :class:`Controller` per agent (:class:`CondensedMPC`,
:class:`UnicycleNMPC`, the fixed-time laws of :mod:`dmpc.fixedtime.agents`),
a :class:`Plant` that moves the agents, a :class:`Transport` that carries their
messages, and one loop, :func:`simulate`, that returns a :class:`SimulationResult`
(:func:`load` reads any saved one back).
"""

from __future__ import annotations

import importlib
from typing import Any

from . import graphs, models
from .agent import Agent
from .controllers import CondensedMPC, Controller, Inbox, Plan, StepInfo, UnicycleNMPC
from .errors import (
    BudgetExceeded,
    DimensionError,
    DMPCError,
    DMPCWarning,
    FallbackWarning,
    GainConditionWarning,
    GraphError,
    InfeasibleBoundsError,
    NonFiniteError,
    NoSpanningTreeWarning,
    ParameterError,
    SolverFailure,
)
from .messages import LEADER, StateMessage
from .models import LinearModel
from .options import TeamOptions
from .plants import Plant
from .results import SimulationResult
from .results import load as _load_result
from .scheduler import simulate
from .transports import Channel, InProcessBus, Transport

__version__ = "0.1.0"

__all__ = [
    "LEADER",
    "Agent",
    "BudgetExceeded",
    "Channel",
    "CondensedMPC",
    "Controller",
    "DMPCError",
    "DMPCWarning",
    "DimensionError",
    "FallbackWarning",
    "GainConditionWarning",
    "GraphError",
    "InProcessBus",
    "Inbox",
    "InfeasibleBoundsError",
    "LinearModel",
    "NoSpanningTreeWarning",
    "NonFiniteError",
    "ParameterError",
    "Plan",
    "Plant",
    "SimulationResult",
    "SolverFailure",
    "StateMessage",
    "StepInfo",
    "TeamOptions",
    "Transport",
    "UnicycleNMPC",
    "graphs",
    "load",
    "models",
    "simulate",
]


def load(path: Any, fleet: Any = None) -> SimulationResult:
    """Read a run back: a result saved by :meth:`SimulationResult.save`, or a ROS 2 run's rosbag2.

    Parameters
    ----------
    path : str or Path
        A result directory (``meta.json`` and its tables, :func:`dmpc.results.load`), or a rosbag2
        folder (``metadata.yaml``: dmpc's recorder's, or ``ros2 bag record`` on the robots).
    fleet : str, Path or Fleet, optional
        The fleet file of the run; required for a bag (:func:`dmpc.ros2.bagresult.load_bag`).

    Returns
    -------
    SimulationResult
        Of the class registered for the run's kind.

    Raises
    ------
    ResultFileError
        A result directory that is missing, incomplete or altered.
    ParameterError
        A bag without ``fleet=``; ``ParameterTypeError`` when ``path`` is not a path.
    """
    from .io import _path_argument

    folder = _path_argument("path", path)
    if (folder / "metadata.yaml").is_file() and not (folder / "meta.json").is_file():
        if fleet is None:
            raise ParameterError(f"{folder} is a rosbag2: give its fleet file, dmpc.load(path, fleet=FILE)")
        from .ros2.bagresult import load_bag

        return load_bag(folder, fleet)
    if fleet is not None:
        raise ParameterError(f"fleet= is for rosbag2 folders; {folder} is not one (it has no metadata.yaml)")
    return _load_result(folder)


#: Subpackages imported on first access (``dmpc.scenarios`` registers every scenario, ``dmpc.runtime`` needs Zenoh).
_LAZY = ("scenarios", "fixedtime", "runtime", "plotting", "metrics", "controllers", "plants", "transports", "bench")


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
