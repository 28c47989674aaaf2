r"""Fixed-time tracking and leader-follower consensus of unicycles in chained form (thesis 2.5-2.6).

Two protocols act on the extended chained form (2.49) of :mod:`dmpc.fixedtime.chained`
(state ``(theta, omega, q2, q3)``, input ``(u1, u2)``, matched disturbance ``(d1, d2)``):

* :class:`UnicycleTracking` -- one or several independent robots track a desired
  chained trajectory (2.50): controller (2.54)-(2.56), switching time ``T_s`` of
  Theorem 5 and settling bound ``T = 2 T_s`` (2.57).
* :class:`UnicycleProtocol` -- ``N`` followers on an undirected graph track a
  leader (2.61) they observe through the distributed fixed-time observer (2.66)
  with gains (2.68) (``T_o = 2 pi / eps``, (2.69)), controllers (2.83)-(2.86),
  switching time (2.87) and settling bound ``T = T_s + (T_s - T_o)``.

Both share the two-phase structure: subsystem ``Sigma_1 = (e1, e2)`` (heading and
angular velocity) is a disturbed double integrator stabilised first; subsystem
``Sigma_2 = (e3, zeta)`` with ``zeta = e4 x_{2,ref}`` is stabilised after
``T_s`` by dividing by the reference angular velocity (Assumptions 5/9:
``x_{2,ref} != 0``).

Corrections to the thesis (``literal=False``, the default; ``literal=True``
implements the equations as printed; see ``docs/fixedtime_unicycle.md``):

* In ``Sigma_2`` the disturbance enters the ``zeta`` dynamics multiplied by the
  reference angular velocity ((2.60): ``d2 x_{2,d}``; (2.93): ``x_{2,0}(d_2 -
  u_{2,0})``), so the sign gain must dominate ``|x_{2,ref}| d_max`` and not
  ``d_max``: the corrected laws use ``d_{2,max} |x_{2,d}|`` in (2.55) and
  ``b |hat x_{2,0}|`` in (2.85).
* (2.85) feeds forward ``e_4 d/dt hat x_{2,0}``, the derivative of a sliding-mode
  estimate; the corrected law dominates ``|e_4| u_{1,0}^{max}`` by the sign gain
  instead.
* (2.87) with the 2.6.2 gains gives ``T_s = 6 s`` and ``T = 11 s``, not the
  printed 4.5 s and 9 s; the bounds reported here are the formulas' values.

Numerics
--------
The laws are discontinuous and stiff.  In continuous time both classes plug
into the shared ODE engine :func:`dmpc.fixedtime.simulation.simulate` through a
per-run adapter that supplies the protocol-specific implicit pieces:

* observer: implicit Euler of the *coupled* set-valued observer (sign and
  quadratic terms, all followers at once, an exact active-set solve);
* controller: the sign multiplier is chosen so that the semi-implicit Euler
  step lands on the sliding surface when it can (Filippov equivalent control,
  Acary-Brogliato), the power terms are explicit.

With ``sample_period`` the robots are agents of :mod:`dmpc.fixedtime.agents`
in :func:`dmpc.simulate`, using the protocols' local laws
(:meth:`UnicycleProtocol.law`, :meth:`UnicycleTracking.law`):

* observer (consensus): the coupled implicit step approached by ``rounds``
  exchanges within the sample (:class:`~dmpc.strategies.ExchangeRounds`; each
  round a Jacobi sweep, implicit in the agent's own estimate and explicit in
  its neighbours' latest corrections), then the drift over the sample.  The
  sweeps contract like the averaging matrix ``D^-1 A`` (0.89 per round on the
  Fig. 2.2 stand-in graph), so the default :attr:`UnicycleProtocol.exchange_rounds`
  = 30 leaves ``0.89^30 = 3 %`` of the gap to the exact solve; ``rounds=1`` is
  one exchange per sample;
* controller (``scheme="implicit"``): the held input solves the implicit Euler
  discretisation of the *whole* closed-loop law (sign and power terms) over the
  sample period, from the nominal (disturbance-free) model; with
  ``scheme="explicit"`` it is the law evaluated at the sample (thesis Algorithms
  5-6), which chatters and, for large states, diverges at 10 Hz.

Layout
------
This module gathers the chained unicycle laws under one name; each part has its own module:

* :mod:`~dmpc.fixedtime.chained_tracking` -- :class:`UnicycleTracking`;
* :mod:`~dmpc.fixedtime.chained_consensus` -- :class:`UnicycleProtocol`;
* :mod:`~dmpc.fixedtime.chained_laws` -- the controllers (2.54)-(2.56) and (2.83)-(2.86);
* :mod:`~dmpc.fixedtime.sliding_mode` -- :class:`SlidingGains`, :func:`implicit_smc`, :func:`surface_target`;
* :mod:`~dmpc.fixedtime.chained_observer` -- the observer (2.66) with gains (2.68) and its coupled implicit step;
* :mod:`~dmpc.fixedtime.chained_system` -- the chained dynamics (:func:`chained_plant_step`), the checks and
  the post-processing of a run (:data:`STATE_NAMES`);
* :mod:`~dmpc.fixedtime.chained_adapters` -- the per-run bridges to the continuous engine;
* :mod:`~dmpc.fixedtime.chained` -- the chained-form transformation (2.47)-(2.49) and its inverse.
"""

from __future__ import annotations

from .chained_adapters import _ConsensusAdapter, _TrackingAdapter
from .chained_consensus import UnicycleProtocol
from .chained_observer import _implicit_component
from .chained_system import (
    STATE_NAMES,
    _ChainedAdapter,
    _ChainedDynamics,
    _check_pair,
    _gain_issue,
    _post_process,
    _realised_peaks,
    _u2_applied,
    _validate_x0,
    chained_leader_rhs,
    chained_plant_step,
)
from .chained_tracking import UnicycleTracking
from .sliding_mode import SlidingGains, _regularise, _sigma_closed, implicit_smc, surface_target

__all__ = ["STATE_NAMES", "SlidingGains", "UnicycleProtocol", "UnicycleTracking", "implicit_smc", "surface_target"]

# Names of this module before it was split, kept importable from here (the private ones other modules used).
_MOVED = (
    _ChainedAdapter,
    _ChainedDynamics,
    _ConsensusAdapter,
    _TrackingAdapter,
    _check_pair,
    _gain_issue,
    _implicit_component,
    _post_process,
    _realised_peaks,
    _regularise,
    _sigma_closed,
    _u2_applied,
    _validate_x0,
    chained_leader_rhs,
    chained_plant_step,
)
