"""Test sets: QPs recorded along closed-loop DMPC consensus runs, one generator per set.

Each set is a family (single or double integrator, bounds that become active
or that never do) run over a grid of horizons; the QPs are those every agent
solved at every ``stride``-th step.  ``python -m solvers.bench generate``
writes them as ``.npz`` files that qpbenchmark can read (:meth:`solvers.QP.save`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..qp import QP
from .runs import Record, consensus_run, to_qps

#: (Hp, Hu) grid of the test sets: Hp in {5, 10, 20, 40, 60}, Hu in {2, 5, 10, 20}.
HORIZONS: tuple[tuple[int, int], ...] = ((5, 2), (10, 5), (20, 10), (40, 20), (60, 20))
QUICK_HORIZONS: tuple[tuple[int, int], ...] = ((5, 2), (20, 10))

#: Thesis initial conditions (SPEC section 5).
SI_X0 = np.array([[50.0], [-35.0], [60.0], [-200.0]])
DI_X0 = np.array([[10.0, 0.0], [0.0, 0.0], [-2.0, 0.0], [6.0, 0.0]])


def _si(Hp: int, Hu: int, active: bool):
    from dmpc import models
    from dmpc.mpc.condensed import CondensedMPC

    bounds = ((-20.0, 20.0), (-5.0, 5.0)) if active else ((-1e3, 1e3), (-1e3, 1e3))
    return CondensedMPC(models.single_integrator(0.1, 1), Hp, Hu, u_bounds=bounds[0], du_bounds=bounds[1])


def _di(Hp: int, Hu: int, active: bool):
    from dmpc import models
    from dmpc.mpc.condensed import CondensedMPC

    if active:  # input and rate limits plus a soft velocity limit (adds slack variables)
        return CondensedMPC(
            models.double_integrator(0.1, 1), Hp, Hu, u_bounds=(-1.0, 1.0), du_bounds=(-0.5, 0.5),
            x_bounds=((-np.inf, -1.5), (np.inf, 1.5)),
        )  # fmt: skip
    return CondensedMPC(models.double_integrator(0.1, 1), Hp, Hu, u_bounds=(-1e3, 1e3), du_bounds=(-1e3, 1e3))


def _di_degenerate(Hp: int, Hu: int, active: bool):
    from dmpc import models
    from dmpc.mpc.condensed import CondensedMPC

    # u and du boxes equal: with u_prev = 0 the first rows of both blocks coincide, bounds included.
    return CondensedMPC(models.double_integrator(0.1, 1), Hp, Hu, u_bounds=(-0.5, 0.5), du_bounds=(-0.5, 0.5))


@dataclass(frozen=True)
class TestSet:
    """A family of recorded QPs.

    Attributes
    ----------
    name : str
        File-name prefix and report label.
    description : str
    controller : callable
        ``controller(Hp, Hu) -> CondensedMPC``.
    x0 : numpy.ndarray, shape (N, n)
    steps : int
        Closed-loop steps run.
    stride : int
        Record every ``stride``-th step.
    """

    name: str
    description: str
    controller: Callable[[int, int], object]
    x0: np.ndarray
    steps: int = 120
    stride: int = 8

    def records(self, Hp: int, Hu: int, quick: bool = False) -> tuple[object, list[Record]]:
        """Run the loop for one horizon pair; return the controller and the recorded steps."""
        mpc = self.controller(Hp, Hu)
        steps, stride = (24, 6) if quick else (self.steps, self.stride)
        return mpc, [r for r in consensus_run(mpc, self.x0, steps) if r.step % stride == 0]

    def generate(self, Hp: int, Hu: int, quick: bool = False) -> list[QP]:
        """Run the loop for one horizon pair and return its QPs."""
        mpc, recs = self.records(Hp, Hu, quick)
        return to_qps(mpc, recs, f"{self.name}-Hp{Hp}-Hu{Hu}")


SETS: dict[str, TestSet] = {
    s.name: s
    for s in (
        TestSet("si-inactive", "single integrator, loose bounds (never active)",
                lambda Hp, Hu: _si(Hp, Hu, False), SI_X0),
        TestSet("si-active", "single integrator, |u| <= 20, |du| <= 5 (active early)",
                lambda Hp, Hu: _si(Hp, Hu, True), SI_X0),
        TestSet("di-inactive", "double integrator, loose bounds", lambda Hp, Hu: _di(Hp, Hu, False), DI_X0, 240, 16),
        TestSet("di-active", "double integrator, |u| <= 1, |du| <= 0.5, soft |v| <= 1.5",
                lambda Hp, Hu: _di(Hp, Hu, True), DI_X0, 240, 16),
        TestSet("di-degenerate", "double integrator, identical u and du boxes (duplicate active rows)",
                lambda Hp, Hu: _di_degenerate(Hp, Hu, True), DI_X0, 120, 8),
    )
}  # fmt: skip


def generate(
    names: list[str] | None = None, horizons: tuple[tuple[int, int], ...] = HORIZONS, quick: bool = False
) -> dict[tuple[str, int, int], list[QP]]:
    """Return ``{(set name, Hp, Hu): QPs}`` for the chosen sets and horizons."""
    out = {}
    for name in names or list(SETS):
        for Hp, Hu in horizons:
            out[(name, Hp, Hu)] = SETS[name].generate(Hp, Hu, quick=quick)
    return out


def save(problems: dict[tuple[str, int, int], list[QP]], directory: str | Path) -> list[Path]:
    """Write every QP as ``directory/<set>/<name>.npz`` (qpbenchmark layout); return the paths."""
    paths = []
    for (name, _, _), qps in problems.items():
        for qp in qps:
            paths.append(qp.save(Path(directory) / name / f"{qp.name}.npz"))
    return paths
