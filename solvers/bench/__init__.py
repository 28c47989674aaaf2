"""Benchmark harness for the solver layer: ``python -m solvers.bench [--quick] [--sets DIR]``.

It reads QPs recorded by ``dmpc``'s team loop (``.npz`` files, layout in
:mod:`.sets`; the quick grid ships in ``data/quick``) and never imports
``dmpc``.  Modules: :mod:`.sets` (the recording format), :mod:`.harness`
(solvers x presets x recorded QPs), :mod:`.metrics`, :mod:`.table` (the
headline table), :mod:`.team` (the team benchmark: BatchedQP versus per-agent loops),
:mod:`.report`.
"""

from __future__ import annotations

from .harness import PRESETS
from .metrics import shifted_geometric_mean
from .sets import QUICK_SETS, Recording, load, load_dir

__all__ = ["PRESETS", "QUICK_SETS", "Recording", "load", "load_dir", "shifted_geometric_mean"]
