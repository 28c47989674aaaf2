"""The team owns its arrays: one step of the per-agent loop's semantics, as array operations over the team.

:class:`TeamArrays` holds the states ``X`` (L, n), previous inputs ``U`` (L, m), plans (one (rows, Hu, m)
array per controller group), the disturbance estimates, the alive, excluded and dropout masks, the
pinning weights and the formation offsets of ``L = R N`` rows (``R`` runs of ``N`` agents, see
:mod:`dmpc.engine.graphs`).  :meth:`TeamArrays.step` runs step ``k`` of :class:`dmpc.scheduler.Scheduler`
for every row:

1. who is in the team (dropout gaps, exclusions); a rejoining agent forgets its plan;
2. what each agent hears (:class:`~dmpc.engine.links.Links`: the channel's masks);
3. the references (3.14): one sparse product over the heard messages plus the leader term, with
   formation offsets, lifted to the states;
4. the QP vectors, the solves and the fallback (the previous plan shifted) per controller group
   (:class:`~dmpc.engine.groups.Group`);
5. the disturbance, the plant (:class:`~dmpc.engine.plant.RunPlant`), the non-finite policy;
6. the commit (estimates, inputs, shifted plans), the record and the messages of step ``k + 1``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..controllers.contract import NONFINITE_STATUS
from ..errors import DimensionError, NonFiniteError
from ..plants.linear import affine_rows
from ..transports.inprocess import Channel
from ..validation import MAX_MAGNITUDE, numbers
from .graphs import TeamGraphs
from .groups import Group
from .links import Heard, Links
from .plant import RunPlant
from .record import DROPPED, EXCLUDED, ArrayRecord

__all__ = ["TeamArrays", "controller_groups"]

#: A step index no run reaches (an agent without a dropout gap leaves and rejoins "never").
_NEVER = np.iinfo(np.int64).max


def rows_in_range(values: np.ndarray) -> np.ndarray:
    """Per leading row: every entry finite and at most :data:`~dmpc.validation.MAX_MAGNITUDE` in magnitude.

    The array form of :func:`dmpc.validation.in_range` (a NaN compares false, so it fails the test).

    Parameters
    ----------
    values : numpy.ndarray, shape (L, ...)

    Returns
    -------
    numpy.ndarray of bool, shape (L,)
    """
    if not values.size:
        return np.ones(values.shape[0], dtype=bool)
    flat = np.abs(values.reshape(values.shape[0], -1))
    return (flat <= MAX_MAGNITUDE).all(axis=1)


def controller_groups(ctrls: Sequence[Any]) -> list[list[int]]:
    """Group agents by controller: the same object, or controllers with equal descriptions (equal matrices)."""
    by_id: dict[int, int] = {}
    keys: list[Any] = []
    out: list[list[int]] = []
    for i, c in enumerate(ctrls):
        g = by_id.get(id(c))
        if g is None:
            desc = c.describe()
            g = next((a for a, key in enumerate(keys) if key == desc), None)
            if g is None:
                g = len(out)
                keys.append(desc)
                out.append([])
            by_id[id(c)] = g
        out[g].append(i)
    return out


class TeamArrays:
    """``R`` runs of one team (shared controllers and topology) as arrays, stepped together.

    Parameters
    ----------
    teams : sequence of Team
        One validated team per run (:func:`dmpc.scheduler.build_team`), all with the same controllers,
        topology and options; they may differ in initial states, leader, dropout and plant.
    channels : sequence of Channel or None
        Each run's channel.
    steps : int
        Steps that will be run (the record is preallocated).
    solver : str, optional
        The backend name the run was given (``None``: the compiled kernel, another name: that backend per
        agent; ``"batched"``, the former spelling of ``strategy="batched"``, is read as it).
    solver_settings : mapping, optional
    strategy : {None, "batched"}
        ``"batched"``: the compiled kernel with ``solver_settings`` as its settings.
    shared_leader : bool
        The runs share one leader signal (its messages are computed once per step).
    """

    def __init__(self, teams: Sequence[Any], channels: Sequence[Channel | None], steps: int, *,
                 solver: str | None = None, solver_settings: Mapping[str, Any] | None = None,
                 strategy: str | None = None, shared_leader: bool = False):  # fmt: skip
        team = teams[0]
        self.teams = list(teams)
        R, N = len(teams), team.N
        self.R, self.N, self.L = R, N, R * N
        L = self.L
        self.dt = team.dt
        self.topology = team.topology
        ctrls = [a.controller for a in team.agents]
        first = ctrls[0]
        self.n, self.m, self.p = first.n, first.m, first.p
        self.exchange = team.agents[0].exchange
        self.max_age = team.max_age
        self.on_nonfinite = team.on_nonfinite
        self.run_of_row = np.repeat(np.arange(R), N)
        self.local = np.tile(np.arange(N), R)
        # -- the controller groups and how they solve
        self.groups: list[Group] = []
        self.group_of_row = np.empty(L, dtype=np.intp)
        self.local_index = np.empty(L, dtype=np.intp)
        for g, agents in enumerate(controller_groups(ctrls)):
            rows = (np.arange(R)[:, None] * N + np.array(agents)[None, :]).reshape(-1)
            mpc = ctrls[agents[0]]
            mode, settings, workspaces = self._solve_mode(mpc, solver, solver_settings, strategy)
            self.groups.append(Group(mpc, rows, mode, settings, workspaces))
            self.group_of_row[rows] = g
            self.local_index[rows] = np.arange(rows.size)
        self.attach_workspaces()
        self.plan_length = max(grp.Hp for grp in self.groups) if self.exchange == "plan" else None
        self.row_Hp = np.array([grp.Hp for grp in self.groups])[self.group_of_row]
        # -- the rows' state
        self.X = np.array([a.x for t in teams for a in t.agents], dtype=float).reshape(L, self.n)
        self.U = np.array([a.u_prev for t in teams for a in t.agents], dtype=float).reshape(L, self.m)
        self.estimating = bool(team.agents[0].workspace.estimate_disturbance)
        self.D = np.zeros((L, self.m))
        self.has_plan = np.zeros(L, dtype=bool)
        for grp in self.groups:
            grp.W = np.zeros((grp.size, grp.Hu, grp.m))  # type: ignore[attr-defined]
        self.excluded = np.zeros(L, dtype=bool)
        self.excluded_at: list[dict[int, tuple[int, str]]] = [{} for _ in range(R)]
        self.leave = np.full(L, _NEVER, dtype=np.int64)
        self.rejoin = np.full(L, _NEVER, dtype=np.int64)
        for r, t in enumerate(teams):
            for i, (leave, rejoin) in t.dropout.items():
                self.leave[r * N + i] = leave
                self.rejoin[r * N + i] = _NEVER if rejoin is None else rejoin
        self.has_leader = np.array([t.leader is not None for t in teams])
        self.pin = np.concatenate([np.asarray(t.pinning, dtype=float) for t in teams])
        self.pinned = (self.pin > 0.0) & self.has_leader[self.run_of_row]
        offsets = team.agents[0].offsets
        self.offsets = None if offsets is None else np.tile(np.asarray(offsets, dtype=float), (R, 1))
        self.shared_leader = bool(shared_leader)
        self.lead_cur = np.zeros((R, self.p))
        self.lead_plan: np.ndarray | None = None
        self.plants = [RunPlant(t.plant, N, self.dt) for t in teams]
        self._one_product = self._shared_product()
        self.disturbances = [t.disturbance for t in teams]
        # -- messages and record
        self.graphs = TeamGraphs(self.topology, R, team.weighted)
        stats = any(ch is not None and bool(ch.stats) for ch in channels)
        self.record = ArrayRecord(steps, R, N, self.n, self.m, self.p, stats)
        self.links = Links(self.graphs, channels, steps, self.p, self.plan_length, first.output_is_state,
                           self.max_age, self.record)  # fmt: skip
        self.Y = self._outputs(self.X)
        self.own_plan = None if self.plan_length is None else np.zeros((L, self.plan_length, self.p))
        alive = self.in_team(0)
        self._leader(0)
        self._publish(0, alive)
        self.record.sample(0, self.X, self.Y, alive)

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _solve_mode(mpc: Any, solver: str | None, settings: Mapping[str, Any] | None, strategy: str | None
                    ) -> tuple[str, Mapping[str, Any] | None, list[Any] | None]:  # fmt: skip
        if not mpc.constrained:
            return "explicit", None, None
        batched = strategy == "batched" or solver == "batched"
        if batched or (solver is None and not settings):
            return "kernel", dict(settings or {}) if batched else {}, None
        return "rows", None, None  # the workspaces are attached by the caller (they live in the teams' agents)

    def attach_workspaces(self) -> None:
        """Give the per-agent-solver groups the agents' own workspaces (one per row)."""
        for grp in self.groups:
            if grp.mode == "rows":
                grp.workspaces = [self.teams[r].agents[i].workspace
                                  for r, i in zip(self.run_of_row[grp.rows], self.local[grp.rows])]  # fmt: skip

    def describe(self) -> dict[str, Any]:
        """JSON-able description of how the array engine ran (the result's ``meta["strategy"]``)."""
        return {"type": "TeamArrays", "runs": self.R, "groups": [g.describe() for g in self.groups],
                "plant": RunPlant.describe_all(self.plants)}  # fmt: skip

    # ------------------------------------------------------------------ masks
    def in_team(self, k: int) -> np.ndarray:
        """Rows in the team at step ``k`` (not excluded, not in a dropout gap), bool (L,)."""
        return ~self.excluded & ~((self.leave <= k) & (k < self.rejoin))

    def _outputs(self, X: np.ndarray) -> np.ndarray:
        if len(self.groups) == 1:
            return self.groups[0].output(X)
        Y = np.empty((X.shape[0], self.p))
        for grp in self.groups:
            Y[grp.rows] = grp.output(X[grp.rows])
        return Y

    # ------------------------------------------------------------------ the leader
    def _leader(self, k: int) -> None:
        """Take the leader's message of step ``k`` for every run (a sample that is not finite stops the run)."""
        if not self.has_leader.any():
            return
        msgs = [self.teams[0].leader_message(k)] * self.R if self.shared_leader else \
            [t.leader_message(k) for t in self.teams]  # fmt: skip
        cur = np.zeros((self.R, self.p))
        plans = []
        for r, msg in enumerate(msgs):
            if msg is None:
                plans.append(None)
                continue
            c = msg.output_array
            plan = msg.output_plan_array
            values = [np.asarray(msg.state), c, *([] if plan is None else [plan]),
                      *([] if msg.plan is None else [np.asarray(msg.plan)])]  # fmt: skip
            if not all(rows_in_range(np.asarray(v, dtype=float).reshape(1, -1))[0] for v in values):
                prefix = f"run {r}: " if self.R > 1 else ""
                raise NonFiniteError(f"{prefix}leader(t) is not finite at step {k} (t = {k * self.dt:g} s, or in its "
                                     f"preview; NaN, infinite or beyond {MAX_MAGNITUDE:g}): the run stopped",
                                     step=k)  # fmt: skip
            cur[r] = c
            plans.append(plan)
        self.lead_cur = cur
        lengths = {pl.shape[0] for pl in plans if pl is not None}
        self.lead_plan = None
        if lengths:
            P = lengths.pop()
            self.lead_plan = np.zeros((self.R, P, self.p))
            for r, pl in enumerate(plans):
                if pl is not None:
                    self.lead_plan[r] = pl

    # ------------------------------------------------------------------ publishing
    def _publish(self, k: int, rows: np.ndarray) -> None:
        """Publish the messages of step ``k`` of ``rows`` (their state, output and, exchanging plans, predictions)."""
        finite = rows_in_range(self.X) & rows_in_range(self.Y)
        if self.own_plan is not None:
            for grp in self.groups:
                sel = grp.rows[self.has_plan[grp.rows]]
                if sel.size:
                    S, out = grp.predicted_outputs(self.X[sel], self.U[sel], grp.W[self.local_index[sel]])
                    self.own_plan[sel, : grp.Hp] = out
                    finite[sel] &= rows_in_range(S) & rows_in_range(out)
            self.links.publish(k, rows, self.Y, finite, self.own_plan, self.has_plan)
        else:
            self.links.publish(k, rows, self.Y, finite)

    # ------------------------------------------------------------------ references
    def _sums(self, heard: Heard) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
        """``own + sum_j a_ij y_j`` per row (offsets removed), its normaliser, and per-horizon trajectory sums."""
        edges = heard.edges
        off = self.offsets
        y = heard.y if off is None else heard.y - off[edges.sender]
        own = self.Y if off is None else self.Y - off
        trajs: dict[int, np.ndarray] = {}
        if self.exchange != "plan":
            total, mass = edges.heard_sums(heard.used, y)
            return own + total, mass, trajs
        mass = None
        send_Hp = self.row_Hp[edges.sender]
        for hp in sorted({g.Hp for g in self.groups}):
            tiled = np.repeat(y[:, None, :], hp, axis=1)
            plan = heard.plan[:, :hp]  # type: ignore[index]
            if off is not None:
                plan = plan - off[edges.sender][:, None, :]
            usable = heard.has_plan & (send_Hp == hp)  # a plan of another length: its output held (per-agent rule)
            content = np.where(usable[:, None, None], plan, tiled)
            total, mass = edges.heard_sums(heard.used, content.reshape(content.shape[0], hp * self.p))
            mine = self.has_plan & (self.row_Hp == hp)
            own_plan = self.own_plan[:, :hp]  # type: ignore[index]
            if off is not None:
                own_plan = own_plan - off[:, None, :]
            own_traj = np.where(mine[:, None, None], own_plan, np.repeat(own[:, None, :], hp, axis=1))
            trajs[hp] = own_traj + total.reshape(-1, hp, self.p)
        return own, mass, trajs  # type: ignore[return-value]

    def _references(self, grp: Group, act: slice | np.ndarray, count: int, base: np.ndarray, mass: np.ndarray,
                    trajs: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """State references of the ``count`` acting rows ``act`` of a group: constant rows and trajectory rows.

        Returns ``(const (a,), ref (a, n), traj (b,), ref (b, Hp, n))``: positions into ``act`` and references.
        """
        b = self.pin[act]
        pinned = self.pinned[act]
        runs = self.run_of_row[act]
        lead_plan = self.lead_plan if self.lead_plan is not None and self.lead_plan.shape[1] == grp.Hp else None
        m = mass[act]
        off = None if self.offsets is None else self.offsets[act]
        if self.exchange == "plan":
            total = trajs[grp.Hp][act]
            target = lead_plan[runs] if lead_plan is not None else self.lead_cur[runs][:, None, :]
            ref = np.where(
                pinned[:, None, None],
                (total + b[:, None, None] * target) / (m + b)[:, None, None],
                total / m[:, None, None],
            )
            if off is not None:
                ref = ref + off[:, None, :]
            return np.zeros(0, dtype=np.intp), np.zeros((0, grp.n)), np.arange(count), grp.lifted(ref)
        total = base[act]
        with_traj = pinned & (lead_plan is not None)
        traj = np.flatnonzero(with_traj)
        const = np.arange(count) if not traj.size else np.flatnonzero(~with_traj)
        whole = const.size == count
        tc, mc, bc = (total, m, b) if whole else (total[const], m[const], b[const])
        pc = pinned if whole else pinned[const]
        if pc.any():
            lead = self.lead_cur[runs if whole else runs[const]]
            ref_c = np.where(pc[:, None], (tc + bc[:, None] * lead) / (mc + bc)[:, None], tc / mc[:, None])
        else:
            ref_c = tc / mc[:, None]
        if off is not None:
            ref_c = ref_c + (off if whole else off[const])
        ref_t = np.zeros((0, grp.Hp, self.p))
        if traj.size:
            bt = b[traj]
            lead = lead_plan[runs[traj]]  # type: ignore[index]
            ref_t = (total[traj][:, None, :] + bt[:, None, None] * lead) / (m[traj] + bt)[:, None, None]
            if off is not None:
                ref_t = ref_t + off[traj][:, None, :]
        return const, grp.lifted(ref_c), traj, grp.lifted(ref_t)

    # ------------------------------------------------------------------ one step
    def step(self, k: int) -> None:
        """Run step ``k`` for every row (see the module docstring)."""
        rec = self.record
        t = k * self.dt
        g = self.topology.index(k)
        present = self.in_team(k)
        back = present & (self.rejoin == k)
        if back.any():
            self.has_plan[back] = False  # back from a dropout: the old plan is stale
        acting = present
        heard = self.links.collect(k, g, acting, self.excluded)
        if heard.refused is not None:
            rec.refuse(k, heard.refused)
        if rec.stats:
            self._stats(k, acting)
        base, mass, trajs = self._sums(heard)
        u_all = self.U.copy()
        decided = []
        for grp in self.groups:
            act, local, count = self._acting_rows(grp, acting)
            if not count:
                continue
            const, ref_c, traj, ref_t = self._references(grp, act, count, base, mass, trajs)
            X, U = self.X[act], self.U[act]
            D = self.D[act] if self.estimating else None
            if traj.size == 0:
                q, lo, hi = grp.vectors(X, U, ref_c, D)
            elif const.size == 0:
                q, lo, hi = grp.vectors(X, U, ref_t, D)
            else:
                q, lo, hi = np.empty((count, grp.nz)), np.empty((count, grp.nc)), np.empty((count, grp.nc))
                for sel, ref in ((const, ref_c), (traj, ref_t)):
                    q[sel], lo[sel], hi[sel] = grp.vectors(X[sel], U[sel], ref, None if D is None else D[sel])
            z, found, status, iters, solve_time = grp.solve(local, q, lo, hi)
            W_new = z[:, : grp.nw].reshape(count, grp.Hu, grp.m)
            first = grp.first_input(U, W_new)
            usable = found & np.isfinite(first).all(axis=1)
            if usable.all():
                decision, u = W_new, first
            else:  # the fallback: the previous plan shifted (or the held input), as the per-agent rule
                W_fb = np.where(self.has_plan[act][:, None, None], grp.W[local], grp.hold(U))  # type: ignore[attr-defined]
                decision = np.where(usable[:, None, None], W_new, W_fb)
                u = np.where(usable[:, None], first, grp.first_input(U, W_fb))
            u_all[act] = u
            decided.append((grp, act, local, decision, u, status, iters, solve_time))
            rec.fallback[k, act] = ~usable
            if not isinstance(status, str):
                for row in np.arange(self.L)[act][status == NONFINITE_STATUS].tolist():
                    self._exclude(row, k, "the solver's input (its reference or QP data overflowed)")
        u_all[self.excluded] = 0.0  # out of the team: zero input (the plant's answer for it is not used)
        applied = u_all
        if any(d is not None for d in self.disturbances):
            before = self.excluded.copy()
            D = self._disturbance(k, t, present & ~before)
            applied = u_all + np.where(before[:, None], 0.0, D)
        X_next = self._plant(t, applied)
        Y_next = self._check_states(k, X_next)
        commit = present & ~self.excluded
        for grp, act, local, decision, u, status, iters, solve_time in decided:
            keep = commit[act]
            if not keep.all():
                act = np.arange(self.L)[act][keep]
                local, decision, u = np.arange(grp.size)[local][keep], decision[keep], u[keep]
                status = status if isinstance(status, str) else status[keep]
                iters = iters[keep]
                solve_time = solve_time[keep] if isinstance(solve_time, np.ndarray) else solve_time
            if self.estimating:
                self.D[act] = (X_next[act] - (self.X[act] @ grp.A.T + u @ grp.B.T)) @ grp.B_pinv.T
            rec.u[k, act] = u
            rec.du[k, act] = u - self.U[act]
            if isinstance(status, str):
                rec.codes[k, act] = rec.code(status)
            else:
                rec.codes[k, act] = [rec.code(s) for s in status.tolist()]
            rec.iterations[k, act] = iters
            rec.solve_time[k, act] = solve_time
            self.U[act] = u
            grp.W[local] = grp.shifted(decision)  # type: ignore[attr-defined]
            self.has_plan[act] = True
        if commit.all():
            self.X, self.Y = X_next, Y_next
        else:
            self.X[commit] = X_next[commit]
            self.Y = np.where(commit[:, None], Y_next, self.Y)  # out of the team: state and output frozen
            out = ~commit
            rec.codes[k, out] = np.where(self.excluded[out], rec.code(EXCLUDED), rec.code(DROPPED))
            rec.fallback[k, out] = False
            rec.iterations[k, out] = 0
            rec.u[k, out] = np.nan
            rec.du[k, out] = np.nan
            rec.solve_time[k, out] = np.nan
        rec.graph_index[k] = g
        self._leader(k + 1)
        alive = self.in_team(k + 1)
        self._publish(k + 1, alive)
        rec.sample(k + 1, self.X, self.Y, alive)
        rec.done = k + 1

    def _acting_rows(self, grp: Group, acting: np.ndarray) -> tuple[slice | np.ndarray, slice | np.ndarray, int]:
        """Return the acting rows of a group: team rows, group positions (slices when all act) and count."""
        on = acting[grp.rows]
        if grp.span is not None and on.all():
            return grp.span, slice(0, grp.size), grp.size
        act = grp.rows[on]
        return act, self.local_index[act], act.size

    def _stats(self, k: int, acting: np.ndarray) -> None:
        """Mark the runs whose receivers collected statistics, and the leader's age (0: it is always the newest)."""
        rec = self.record
        on = acting & self.links.row_stats
        rec.stats_seen |= np.bincount(self.run_of_row[on], minlength=self.R) > 0
        lead = on & self.pinned
        if lead.any():
            rec.leader_age[k, lead] = 0.0
            rec.leader_seen |= np.bincount(self.run_of_row[lead], minlength=self.R) > 0

    # ------------------------------------------------------------------ the plant and the non-finite policy
    def _disturbance(self, k: int, t: float, present: np.ndarray) -> np.ndarray:
        N, m = self.N, self.m
        D = np.zeros((self.L, m))
        for r, fn in enumerate(self.disturbances):
            if fn is None:
                continue
            rows = slice(r * N, (r + 1) * N)
            d = numbers(f"disturbance(t, x) at t = {t:g} s", fn(t, self.X[rows].copy()), f"({N}, {m})")
            if d.shape != (N, m):
                raise DimensionError(f"disturbance(t, x) must return an array of shape ({N}, {m}), got shape {d.shape}")
            D[rows] = d
        bad = ~rows_in_range(D) & present
        for row in np.flatnonzero(bad):
            self._exclude(int(row), k, "the disturbance")
        return np.where(bad[:, None], 0.0, D)

    def _plant(self, t: float, applied: np.ndarray) -> np.ndarray:
        N = self.N
        if self.R == 1:
            return self.plants[0].step(t, self.dt, self.X, applied)
        if self._one_product is not None:  # every run is the same noise-free linear plant: one product
            A, B = self._one_product
            return affine_rows(A, B, self.X, applied)
        out = np.empty_like(self.X)
        for r, plant in enumerate(self.plants):
            rows = slice(r * N, (r + 1) * N)
            out[rows] = plant.step(t, self.dt, self.X[rows], applied[rows])
        return out

    def _shared_product(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Return ``(A, B)`` when every run's plant is one noise-free linear model (one product), else ``None``."""
        pieces = [p.pieces for p in self.plants]
        if any(p is None or len(p) != 1 for p in pieces) or any(p.noise is not None for p in self.plants):
            return None
        A, B, _ = pieces[0][0]  # type: ignore[index]
        same = all((pc[0][0] is A or np.array_equal(pc[0][0], A)) and (pc[0][1] is B or np.array_equal(pc[0][1], B))
                   for pc in pieces)  # type: ignore[index]  # fmt: skip
        return (A, B) if same else None

    def _check_states(self, k: int, X_next: np.ndarray) -> np.ndarray:
        """Apply the non-finite policy to the next states and their outputs; return the outputs (L, p)."""
        with np.errstate(over="ignore", invalid="ignore"):  # the rows out of range are excluded, not used
            Y_next = self._outputs(X_next)
        ok = rows_in_range(X_next) & rows_in_range(Y_next)  # a shared output C may scale a state in range up
        bad = ~ok & self.in_team(k)
        for row in np.flatnonzero(bad):
            self._exclude(int(row), k, "the next state")
        return Y_next

    def _exclude(self, row: int, k: int, what: str) -> None:
        """Apply the non-finite policy: stop the run, or take the agent out of its run's team."""
        r, i = divmod(row, self.N)
        if self.on_nonfinite == "raise":
            prefix = f"run {r}: " if self.R > 1 else ""
            raise NonFiniteError(f"{prefix}{what} of agent {i} is not finite at step {k} (t = {k * self.dt:g} s; "
                                 f"NaN, infinite or beyond {MAX_MAGNITUDE:g}); the run stopped (on_nonfinite="
                                 "'exclude' takes the agent out of the team instead)",
                                 agent=i, step=k)  # fmt: skip
        self.excluded[row] = True
        self.excluded_at[r][i] = (k, what)
