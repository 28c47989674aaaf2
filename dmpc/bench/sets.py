"""The benchmark's test sets, recorded by the real team loop into the files ``solvers.bench`` reads.

Each test set is a family (single or double integrator; bounds that become
active or never do; degenerate rows) run over a grid of horizons: 4 agents
from the thesis's initial conditions under its switching graphs G1 -> G2 ->
G3 (``dmpc.graphs.periodic(dmpc.graphs.thesis_ch3_switching())``), exact DAQP
in the loop, double integrators with ``output="state"`` (the thesis's
full-state reference (3.14)).  Every ``stride``-th step's QPs of all agents
are recorded (:class:`~dmpc.bench.QPCapture`, with the sparse formulation
for ``osqp-sparse``) into one file per (set, Hp, Hu).  The team sequences
(:mod:`dmpc.bench.team`: one QP shape over N agents) are recorded alongside.

:func:`record_all` writes a directory of recordings and skips every file
whose specification and loop code are unchanged (digests stored in the file).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from solvers.bench.sets import Recording

from .. import __version__, graphs, models
from ..controllers.mpc import CondensedMPC
from ..renamed import renamed
from ..scheduler import simulate
from .capture import QPCapture
from .team import record_team, team_controller

__all__ = [
    "HORIZONS",
    "QUICK_HORIZONS",
    "QUICK_TEAMS",
    "SETS",
    "TEAMS",
    "Job",
    "TeamSpec",
    "TestSet",
    "code_digest",
    "jobs",
    "record_all",
    "record_set",
]

#: (Hp, Hu) grid of the test sets.
HORIZONS: tuple[tuple[int, int], ...] = ((5, 2), (10, 5), (20, 10), (40, 20), (60, 20))
QUICK_HORIZONS: tuple[tuple[int, int], ...] = ((5, 2), (20, 10))
#: (steps, stride) of every set in the quick grid.
QUICK_RUN = (24, 6)

#: Thesis initial conditions (SPEC section 5).
SI_X0 = np.array([[50.0], [-35.0], [60.0], [-200.0]])
DI_X0 = np.array([[10.0, 0.0], [0.0, 0.0], [-2.0, 0.0], [6.0, 0.0]])


def _si(Hp: int, Hu: int, active: bool) -> CondensedMPC:
    bounds = ((-20.0, 20.0), (-5.0, 5.0)) if active else ((-1e3, 1e3), (-1e3, 1e3))
    return CondensedMPC(models.single_integrator(0.1, 1), Hp, Hu, u_bounds=bounds[0], du_bounds=bounds[1])


def _di_model() -> models.LinearModel:
    return models.double_integrator(0.1, 1, output="state")


def _di(Hp: int, Hu: int, active: bool) -> CondensedMPC:
    if active:  # input and rate limits plus a soft velocity limit (adds slack variables)
        return CondensedMPC(_di_model(), Hp, Hu, u_bounds=(-1.0, 1.0), du_bounds=(-0.5, 0.5),
                            x_bounds=((-np.inf, -1.5), (np.inf, 1.5)))  # fmt: skip
    return CondensedMPC(_di_model(), Hp, Hu, u_bounds=(-1e3, 1e3), du_bounds=(-1e3, 1e3))


def _di_degenerate(Hp: int, Hu: int) -> CondensedMPC:
    # u and du boxes equal: with u_prev = 0 the first rows of both blocks coincide, bounds included.
    return CondensedMPC(_di_model(), Hp, Hu, u_bounds=(-0.5, 0.5), du_bounds=(-0.5, 0.5))


def thesis_topology() -> graphs.PeriodicTopology:
    """Return the thesis's switching graphs G1 -> G2 -> G3, one step each."""
    return graphs.periodic(graphs.thesis_ch3_switching())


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
    x0 : numpy.ndarray, shape (4, n)
    steps : int
        Closed-loop steps run.
    stride : int
        Record every ``stride``-th step.
    """

    __test__ = False  # not a pytest class

    name: str
    description: str
    controller: Callable[[int, int], CondensedMPC]
    x0: np.ndarray
    steps: int = 120
    stride: int = 8

    def run(self, quick: bool = False) -> tuple[int, int]:
        """Return ``(steps, stride)`` of the run for the grid (``quick``: 24 steps, every 6th)."""
        return QUICK_RUN if quick else (self.steps, self.stride)

    def spec(self, Hp: int, Hu: int, quick: bool = False) -> dict[str, Any]:
        """Return what determines the recording (hashed into ``spec_digest``)."""
        steps, stride = self.run(quick)
        return {"set": self.name, "controller": self.controller(Hp, Hu).describe(), "x0": self.x0.tolist(),
                "steps": steps, "stride": stride, "topology": "periodic(thesis_ch3_switching())",
                "loop_solver": "daqp", "sparse": True}  # fmt: skip

    def record(self, Hp: int, Hu: int, quick: bool = False) -> Recording:
        """Run the loop for one horizon pair and return the recording (``NAME-HpX-HuY``)."""
        steps, stride = self.run(quick)
        mpc = self.controller(Hp, Hu)
        rec = QPCapture(stride=stride, sparse=True)
        simulate(mpc, thesis_topology(), self.x0, steps, {"solver": "daqp"}, hooks=[rec], progress=False)
        meta = {**self.spec(Hp, Hu, quick), "grid": "quick" if quick else "full"}
        return rec.recording(f"{self.name}-Hp{Hp}-Hu{Hu}", kind="set", family=self.name,
                             description=self.description, meta=meta)  # fmt: skip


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
                _di_degenerate, DI_X0, 120, 8),
    )
}  # fmt: skip


def record_set(name: str, Hp: int, Hu: int, quick: bool = False) -> Recording:
    """Record test set ``name`` at ``(Hp, Hu)`` (see :attr:`SETS`)."""
    if name not in SETS:
        raise KeyError(f"unknown test set {name!r}; known: {', '.join(SETS)}")
    return SETS[name].record(Hp, Hu, quick)


@dataclass(frozen=True)
class TeamSpec:
    """One team recording: ``steps`` steps of N agents after ``warmup`` (see :func:`dmpc.bench.team.record_team`).

    ``kind="table"`` is the sequence of the headline table and the wrapper-overhead measurement.
    """

    N: int
    Hp: int
    Hu: int
    steps: int
    warmup: int = 15
    seed: int = 0
    kind: str = "team"

    @property
    def name(self) -> str:
        """File stem."""
        return f"{self.kind}-N{self.N}-Hp{self.Hp}-Hu{self.Hu}"

    def spec(self) -> dict[str, Any]:
        """Return what determines the recording (hashed into ``spec_digest``)."""
        return {"kind": self.kind, "N": self.N, "steps": self.steps, "warmup": self.warmup, "seed": self.seed,
                "controller": team_controller(self.Hp, self.Hu).describe(), "loop_solver": "daqp"}  # fmt: skip

    def record(self) -> Recording:
        """Run the team and return the recording."""
        rec = record_team(self.N, self.steps, self.Hp, self.Hu, seed=self.seed, warmup=self.warmup, kind=self.kind)
        rec.meta.update(self.spec())
        return rec


#: The team benchmark's recordings (N = 100/1000/10000, Hp = 10/30) and the headline table's sequence.
TEAMS: tuple[TeamSpec, ...] = (
    *(TeamSpec(N, Hp, Hu, 4 if N >= 10000 else 8) for Hp, Hu in ((10, 5), (30, 10)) for N in (100, 1000, 10000)),
    TeamSpec(20, 10, 5, 10, seed=7, kind="table"),
)
QUICK_TEAMS: tuple[TeamSpec, ...] = (TeamSpec(100, 10, 5, 3), TeamSpec(8, 10, 5, 5, seed=7, kind="table"))

#: Sources whose change re-records (the loop, the controllers, the backends, the QP capture and the file layout).
_CODE = ("scheduler.py", "agent.py", "strategies.py", "messages.py", "models.py", "validation.py", "controllers",
         "graphs", "plants", "transports", "bench/capture.py", "bench/sets.py", "bench/team.py")  # fmt: skip


def code_digest() -> str:
    """SHA-256 over the sources that decide what the loop records (dmpc's loop and controllers, solvers' backends)."""
    import solvers

    root, sroot = Path(__file__).resolve().parents[1], Path(solvers.__file__).resolve().parent
    files: list[tuple[str, Path]] = []
    for item in _CODE:
        p = root / item
        files += [(f"dmpc/{f.relative_to(root)}", f) for f in (sorted(p.rglob("*.py")) if p.is_dir() else [p])]
    backends = [*sorted(sroot.glob("*.py")), sroot / "bench" / "sets.py"]
    files += [(f"solvers/{f.relative_to(sroot)}", f) for f in backends]
    h = hashlib.sha256()
    for label, f in files:
        h.update(label.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _digest(spec: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class Job:
    """One file to record: its stem, spec and the function that records it."""

    name: str
    spec: dict[str, Any]
    run: Callable[[], Recording]


def jobs(quick: bool = False) -> list[Job]:
    """Return the recordings of the quick or the full grid: every (set, Hp, Hu), the teams, the table sequence."""
    out = []
    for ts in SETS.values():
        for Hp, Hu in QUICK_HORIZONS if quick else HORIZONS:
            out.append(Job(f"{ts.name}-Hp{Hp}-Hu{Hu}", ts.spec(Hp, Hu, quick),
                           lambda ts=ts, Hp=Hp, Hu=Hu: ts.record(Hp, Hu, quick)))  # fmt: skip
    for fs in QUICK_TEAMS if quick else TEAMS:
        out.append(Job(fs.name, fs.spec(), fs.record))
    return out


def _stored_digests(path: Path) -> tuple[str, str] | None:
    try:
        with np.load(path, allow_pickle=False) as d:
            return str(d["spec_digest"]), str(d["code_digest"])
    except (OSError, KeyError, ValueError):
        return None


#: Former file stems of a job's recording: the team benchmark's files were ``fleet-N...`` (kind ``"fleet"``).
_FORMER_PREFIXES = {"team-": "fleet-"}


def _rename_former(directory: Path, job: Job, path: Path, spec: str, log: Callable[[str], None] | None) -> None:
    """Move a recording written under the job's former name (``fleet-...``) to its name, so none is read twice.

    An up-to-date former file (its spec digest is the job's with the former kind) is saved again under the
    new name and kind; a stale one is removed (the job records it again), as :func:`record_all` replaces
    any stale recording of its directory.
    """
    import warnings

    for new, old in _FORMER_PREFIXES.items():
        if not job.name.startswith(new):
            continue
        former = directory / f"{old}{job.name[len(new) :]}.npz"
        if not former.exists():
            continue
        former_spec = _digest({**job.spec, "kind": old.rstrip("-")})
        stored = _stored_digests(former)
        if not path.exists() and stored is not None and stored[0] == former_spec:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)  # the former kind: what is being renamed
                rec = Recording.load(former)
            rec.name = job.name
            rec.meta.update({**job.spec, "spec_digest": spec})
            rec.save(path)
            what = f"renamed to {path.name}"
        else:
            what = "removed (stale or superseded)"
        former.unlink()
        if log:
            log(f"[record] {former.name}: the former name of {job.name}, {what}")


def record_all(
    directory: str | Path, quick: bool = False, force: bool = False, log: Callable[[str], None] | None = None
) -> list[Path]:
    """Record the grid into ``directory`` (one ``.npz`` per job), skipping files that are up to date.

    A file is up to date when its ``spec_digest`` (the job's specification)
    and ``code_digest`` (:func:`code_digest`) match.  A file under a job's
    former name (``fleet-N...``: the team benchmark's recordings) is moved to
    the job's name; other files of the directory that belong to no job are
    left alone.

    Parameters
    ----------
    directory : path
        Where the recordings go (created if needed).
    quick : bool
        The quick grid (what ships in ``solvers/bench/data/quick``).
    force : bool
        Re-record every file.
    log : callable, optional
        Receives one progress line per file.

    Returns
    -------
    list of Path
        The job's files, in job order.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    code = code_digest()
    paths = []
    for job in jobs(quick):
        path = directory / f"{job.name}.npz"
        spec = _digest(job.spec)
        _rename_former(directory, job, path, spec, log)
        if not force and _stored_digests(path) == (spec, code):
            if log:
                log(f"[record] {job.name}: up to date")
        else:
            rec = job.run()
            rec.meta.update({"spec_digest": spec, "code_digest": code, "dmpc_version": __version__})
            rec.save(path)
            if log:
                log(f"[record] {job.name}: {len(rec)} QPs -> {path}")
        paths.append(path)
    return paths


#: Former names (the team benchmark was called the fleet benchmark), served with a DeprecationWarning.
__getattr__ = renamed(__name__, {"FleetSpec": ("dmpc.bench.sets.TeamSpec", TeamSpec),
                                 "FLEETS": ("dmpc.bench.sets.TEAMS", TEAMS),
                                 "QUICK_FLEETS": ("dmpc.bench.sets.QUICK_TEAMS", QUICK_TEAMS)})  # fmt: skip
