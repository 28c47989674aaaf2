"""Fixed-time leader-follower consensus: the thesis's chapter 2 comparators.

* :class:`LeaderFollowerNetwork` -- follower graph and leader pinning (Assumption 1);
* :class:`SingleIntegratorProtocol` -- observer (2.7), gains (2.9), controller (2.17), bound (2.18);
* :class:`DoubleIntegratorProtocol` -- observer (2.23), gains (2.25), controller (2.35)-(2.36), bound (2.37);
* :class:`UnicycleProtocol`, :class:`UnicycleTracking` -- chained-form unicycle (when available);
* :class:`BoundedUnicycleTracking`, :class:`BoundedUnicycleProtocol` -- the same tasks under the robot's
  limits (``|v| <= v_max``, ``|omega| <= omega_max``) with the path-frame law :class:`PathFrameLaw`;
* :func:`simulate` / :class:`FixedTimeSystem` -- the stiff-safe engine: continuous time (an ODE
  engine) or sampled data (the followers as agents of :mod:`dmpc.fixedtime.agents` in
  :func:`dmpc.simulate`), implicit or explicit discretisation of the sign terms;
* :class:`FixedTimeResult` -- the ``"fixed-time"`` kind of :class:`dmpc.SimulationResult`
  (measures, plots; :func:`dmpc.load` reads it back);
* :mod:`~dmpc.fixedtime.bounds` and :mod:`~dmpc.fixedtime.signals` -- settling-time formulas, ``sig``.

Example
-------
>>> import numpy as np
>>> from dmpc import fixedtime as ft
>>> from dmpc.graphs import thesis_fig22_followers
>>> net = ft.LeaderFollowerNetwork(*thesis_fig22_followers())
>>> p = ft.SingleIntegratorProtocol(net, alpha=0.5, beta=0.5, a=0.3, eps=np.pi, u0_max=0.1, d_max=0.2)
>>> round(p.settling_bound, 2)
7.28
"""

from __future__ import annotations

from .bounds import (
    di_observer_time,
    di_settling_bound,
    di_tight_bound,
    lemma2_bound,
    remark1_bound,
    si_observer_time,
    si_remark1_bound,
    si_settling_bound,
    sqrt_comparison_time,
)
from .double import DoubleIntegratorProtocol, sliding_surface
from .network import LeaderFollowerNetwork
from .result import FixedTimeResult
from .signals import implicit_observer_step, implicit_sign_power, sig, sign
from .simulation import FixedTimeSystem, simulate
from .single import SingleIntegratorProtocol

__all__ = [
    "DoubleIntegratorProtocol",
    "FixedTimeResult",
    "FixedTimeSystem",
    "LeaderFollowerNetwork",
    "SingleIntegratorProtocol",
    "di_observer_time",
    "di_settling_bound",
    "di_tight_bound",
    "implicit_observer_step",
    "implicit_sign_power",
    "lemma2_bound",
    "remark1_bound",
    "si_observer_time",
    "si_remark1_bound",
    "si_settling_bound",
    "sig",
    "sign",
    "simulate",
    "sliding_surface",
    "sqrt_comparison_time",
]

try:  # chained-form helpers (optional part of the package)
    from . import chained as chained
    from .chained import *  # noqa: F403

    __all__ += ["chained", *chained.__all__]
except ImportError:  # pragma: no cover - depends on the unicycle part being present
    pass

try:
    from .unicycle import UnicycleProtocol, UnicycleTracking

    __all__ += ["UnicycleProtocol", "UnicycleTracking"]
except ImportError:  # pragma: no cover
    pass

from .bounded import BoundedUnicycleProtocol, BoundedUnicycleTracking
from .bounded_sliding import BoundedSliding
from .pathframe import PathFrameLaw

__all__ += ["BoundedSliding", "BoundedUnicycleProtocol", "BoundedUnicycleTracking", "PathFrameLaw"]
