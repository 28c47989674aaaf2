r"""Bounded fixed-time tracking and consensus of unicycles under the robot's limits (Minilab: 0.8 m/s, 2 rad/s).

The thesis's unicycle laws (:mod:`dmpc.fixedtime.unicycle`, Theorems 5-7) are
global but unbounded (their sign gains command thousands of m/s in transients)
and lose controllability on straight references (Assumption 5).  The laws here
keep their two-subsystem sliding-mode structure but build the chained form on
the reference's path (:mod:`dmpc.fixedtime.pathframe`), bound every term, and
discretise the homogeneous terms consistently (:mod:`dmpc.fixedtime.consistent`,
:mod:`dmpc.fixedtime.bounded_sliding`):

* :class:`BoundedUnicycleTracking` -- robots track a reference ``(x_d, y_d,
  theta_d, v_d, omega_d)`` they know at every sample (thesis Algorithm 5);
* :class:`BoundedUnicycleProtocol` -- followers estimate a leader with the
  distributed fixed-time observer of (2.66), written for the leader's pose and
  speeds (gains (2.68), three cascaded stages: ``T_o = 3 pi / eps``), and each
  tracks the estimate shifted by its world-frame formation offset; they hold
  still until ``T_o`` (as (2.83)-(2.85) do).

The state of a robot is ``(x, y, theta, v, omega)``: its pose and the speeds it
was last commanded (held over the sample); the input is the command ``(v, omega)``.
The settling bound with the limits in it, its assumptions and its proof are in
``docs/fixedtime_unicycle.md`` (section 7): it is semi-global (it grows with the
initial error, as it must under bounded speeds) and is fixed-time once the error is
inside the region where no limit binds.

Layout
------
This module gathers the bounded unicycle laws under one name; each part has its own module:

* :mod:`~dmpc.fixedtime.bounded_tracking` -- :class:`BoundedUnicycleTracking`;
* :mod:`~dmpc.fixedtime.bounded_consensus` -- :class:`BoundedUnicycleProtocol` (its observer gains
  from :mod:`~dmpc.fixedtime.chained_observer`);
* :mod:`~dmpc.fixedtime.bounded_base` -- what both share: the decision, the bound, the result;
* :mod:`~dmpc.fixedtime.bounded_system` -- the pose-and-speed state (:data:`STATE_NAMES`, :data:`UNITS`),
  :func:`twist_leader_rhs`, :func:`twist_plant_step`, the input checks, :func:`as_chained`, :func:`path_errors`;
* :mod:`~dmpc.fixedtime.bounded_adapters` -- the per-run bridges to the continuous engine.
"""

from __future__ import annotations

from .bounded_adapters import _Adapter, _ConsensusAdapter, _TrackingAdapter
from .bounded_base import _BoundedBase
from .bounded_consensus import BoundedUnicycleProtocol
from .bounded_system import (
    NOT_STARTED,
    STATE_NAMES,
    UNITS,
    _fixed_steps,
    _leader_state,
    _validate_states,
    as_chained,
    path_errors,
    twist_leader_rhs,
    twist_plant_step,
)
from .bounded_tracking import BoundedUnicycleTracking

__all__ = [
    "STATE_NAMES",
    "UNITS",
    "BoundedUnicycleProtocol",
    "BoundedUnicycleTracking",
    "as_chained",
    "twist_leader_rhs",
    "twist_plant_step",
]

# Names of this module before it was split, kept importable from here (the private ones too).
_MOVED = (_Adapter, _BoundedBase, _ConsensusAdapter, _TrackingAdapter, _fixed_steps, _leader_state, _validate_states,
          NOT_STARTED, path_errors)  # fmt: skip
