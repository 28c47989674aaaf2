"""The solver benchmark's dmpc side: QPs recorded by the real team loop, and the controller-side measurements.

- :class:`QPCapture` (:mod:`.capture`): the QP capture, a :func:`dmpc.simulate` hook
  that stores every agent's condensed QP (and, optionally, its sparse form) into
  the ``.npz`` layout that ``solvers.bench`` reads;
- :mod:`.sets`: the test sets (thesis scenarios over a horizon grid) and the
  team sequences (:mod:`.team`, the team benchmark), recorded with :func:`~.sets.record_all`;
- :mod:`.overhead` (``CondensedMPC.solve`` versus the native solvers) and
  :mod:`.thesis` (the default ``osqp`` backend's first move in the thesis's
  closed loops): measurements of dmpc, not of the solvers;
- :mod:`.engines` (``python -m dmpc.bench.engines``): the array engine against
  the per-agent loop, CPU per agent-step from 10 to 100,000 agents, and a
  Monte Carlo study as one batch (its report section: :mod:`.engines_report`);
- ``dmpc bench`` (:mod:`.__main__`): records, runs ``solvers.bench`` on the
  files, adds these tables and writes the report.
"""

from __future__ import annotations

from ..renamed import renamed
from .capture import QPCapture

__all__ = ["QPCapture"]

__getattr__ = renamed(__name__, {"QPRecorder": ("dmpc.bench.QPCapture", QPCapture)})
