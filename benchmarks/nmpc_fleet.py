"""Former name of ``benchmarks/nmpc_team.py`` (the team RTI step against the per-agent RTI loop).

Kept for one release: it warns (:class:`DeprecationWarning`) and runs ``nmpc_team.py`` with the same
arguments, which writes ``team.csv`` and ``team.json``.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import nmpc_team

if __name__ == "__main__":
    warnings.warn("benchmarks/nmpc_fleet.py is now benchmarks/nmpc_team.py (its files team.csv and team.json); "
                  "the old name will be removed in a later release", DeprecationWarning, stacklevel=1)  # fmt: skip
    nmpc_team.main()
