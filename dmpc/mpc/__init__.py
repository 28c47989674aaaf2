"""Condensed per-agent MPC (SPEC section 3)."""

from __future__ import annotations

from .condensed import FORMS, CondensedMPC, MPCWorkspace, SolveInfo
from .prediction import incremental_matrices, positional_matrices

__all__ = ["FORMS", "CondensedMPC", "MPCWorkspace", "SolveInfo", "incremental_matrices", "positional_matrices"]
