"""Benchmark harness for the solver layer: ``python -m solvers.bench [--quick]``.

Modules: :mod:`.runs` (closed-loop recorder), :mod:`.sets` (test sets, one
generator each), :mod:`.harness` (solvers x presets x problems),
:mod:`.metrics`, :mod:`.table` (the headline table and wrapper overheads),
:mod:`.fleet` (BatchedQP versus per-agent loops), :mod:`.report`.
"""

from __future__ import annotations

from .harness import PRESETS
from .metrics import shifted_geometric_mean

__all__ = ["PRESETS", "shifted_geometric_mean"]
