"""What every agent hears at one step: the channel's effects as masks over the links.

The per-agent loop asks the in-process bus, for every receiver and in-neighbour, for the newest message
the link holds (:meth:`dmpc.InProcessBus.collect`).  Here the same rule runs over all links at once:

- **ideal links** (no channel, or a channel without loss, bursts, delay or noise): a link holds the
  sender's newest message (its step and content are the sender's last publication);
- **other channels**: a link holds the newest message that has arrived over it, updated when the
  receiver collects: the candidates are the sender's publications from ``k - delay`` down to the one it
  holds, newest first, and the first that survives its loss draw wins.  The draws are the bus's own
  (:meth:`~dmpc.InProcessBus.arrives`: a function of seed, sender, receiver and step, Gilbert-Elliott
  chains included), made only for links that lose messages, so a seeded lossy channel loses the same
  messages here as in the per-agent loop; measurement noise is the bus's draw too
  (:meth:`~dmpc.InProcessBus.measure`).

Then the loop's filters: ``max_age`` (older messages are not used), messages that are not finite (refused
and counted), senders out of the team (excluded: not heard; in a dropout gap: their newest message stays).
With ``Channel(stats=True)`` the bus's statistics (``age_steps``, ``fresh``, ``leader_age``) are written to
the record.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..messages import StateMessage
from ..transports.inprocess import Channel, InProcessBus
from .graphs import GraphLinks, TeamGraphs

__all__ = ["Heard", "Links"]


@dataclass
class Heard:
    """The messages of one step on the edges of the active graph.

    Attributes
    ----------
    edges : GraphLinks
        The active graph's edges.
    used : numpy.ndarray of bool, shape (E,)
        The edge's message is used (held, young enough, finite, sender in the team).
    y : numpy.ndarray, shape (E, p)
        The output each edge's message carries (as measured by its receiver).
    plan : numpy.ndarray, shape (E, H, p) or None
        The predicted outputs it carries (plan exchange), valid where ``has_plan``.
    has_plan : numpy.ndarray of bool, shape (E,) or None
    refused : numpy.ndarray of int, shape (L,), or None
        Messages refused per receiver because they were not finite (``None``: none was).
    """

    edges: GraphLinks
    used: np.ndarray
    y: np.ndarray
    plan: np.ndarray | None
    has_plan: np.ndarray | None
    refused: np.ndarray | None


class Links:
    """Per-link state of the team's messages over ``R`` runs, each with its own channel.

    Parameters
    ----------
    graphs : TeamGraphs
    channels : sequence of Channel or None, length R
    steps : int
        Steps of the run (the size of the message history kept for delayed or lossy links).
    p : int
        Size of the shared output.
    plan_length : int or None
        Longest plan broadcast (plan exchange), ``None`` when agents exchange states only.
    output_is_state : bool
        Messages carry no separate output (the output is the state).
    max_age : int or None
        Messages older than this many steps are not used.
    record : ArrayRecord
        The run's record: the history of states and outputs is read from it (a message published at
        ``s`` carries the recorded state of ``s``).
    """

    def __init__(self, graphs: TeamGraphs, channels: Sequence[Channel | None], steps: int, p: int,
                 plan_length: int | None, output_is_state: bool, max_age: int | None, record: Any):  # fmt: skip
        self.graphs = graphs
        self.record = record
        self.max_age = max_age
        self.output_is_state = output_is_state
        L, E = graphs.L, graphs.n_links
        self.buses = [InProcessBus(ch, N=graphs.N) for ch in channels]
        ideal = np.array([ch is None or ch.ideal for ch in channels])
        self.stats_runs = np.array([ch is not None and bool(ch.stats) for ch in channels])
        lossy = np.array([ch is not None and (float(ch.loss) > 0.0 or ch.bursty) for ch in channels])
        noisy = np.array([ch is not None and ch.noisy for ch in channels])
        delay = np.array([0 if ch is None else int(ch.delay) for ch in channels])
        run = graphs.run
        self.link_ideal = ideal[run]
        self.link_lossy = lossy[run]
        self.link_noisy = noisy[run]
        self.link_delay = delay[run]
        self.any_held = not bool(ideal.all())  # some link holds messages of its own (delay, loss, noise)
        self.any_noisy = bool(noisy.any())
        self.any_stats = bool(self.stats_runs.any())
        self.row_stats = np.repeat(self.stats_runs, graphs.N)
        # What each link holds (non-ideal runs) and what each receiver was last given (statistics).
        self.link_step = np.full(E, -1, dtype=np.int64)
        self.given = np.full(E, -1, dtype=np.int64)
        self.noisy_y = np.zeros((E, p)) if self.any_noisy else None
        # The newest publication of every sender (ideal links) ...
        self.pub_step = np.full(L, -1, dtype=np.int64)
        self.pub_y = np.zeros((L, p))
        self.pub_finite = np.ones(L, dtype=bool)
        self.plan_length = plan_length
        if plan_length is not None:
            self.pub_plan = np.zeros((L, plan_length, p))
            self.pub_has_plan = np.zeros(L, dtype=bool)
        # ... and, for the other links, every publication's plan and finiteness (states and outputs: the record).
        if self.any_held:
            self.hist_finite = np.ones((steps + 1, L), dtype=bool)
            if plan_length is not None:
                self.hist_plan = np.zeros((steps + 1, L, plan_length, p))
                self.hist_has_plan = np.zeros((steps + 1, L), dtype=bool)

    # ------------------------------------------------------------------ publishing
    def publish(self, k: int, rows: np.ndarray, y: np.ndarray, finite: np.ndarray, plan: np.ndarray | None = None,
                has_plan: np.ndarray | None = None) -> None:  # fmt: skip
        """Publish the messages of step ``k`` of ``rows`` (bool (L,)): outputs (L, p), finiteness, plans."""
        self.pub_step[rows] = k
        self.pub_y[rows] = y[rows]
        self.pub_finite[rows] = finite[rows]
        if self.plan_length is not None and plan is not None and has_plan is not None:
            self.pub_plan[rows] = plan[rows]
            self.pub_has_plan[rows] = has_plan[rows]
        if self.any_held:
            self.hist_finite[k] = finite
            if self.plan_length is not None and plan is not None and has_plan is not None:
                self.hist_plan[k] = plan
                self.hist_has_plan[k] = has_plan & rows

    # ------------------------------------------------------------------ collecting
    def collect(self, k: int, g: int, acting: np.ndarray, excluded: np.ndarray) -> Heard:
        """Return what the acting receivers hear at step ``k`` over graph ``g``, and record the statistics."""
        edges = self.graphs.graph(g)
        send, recv = edges.sender, edges.receiver
        sources = acting[recv] & ~excluded[send]  # the per-agent loop asks only for senders still in the team
        step = self.pub_step[send]
        if self.any_held:
            held = ~self.link_ideal[edges.link]
            if held.any():
                self._update(k, edges, sources & held)
                step = np.where(held, self.link_step[edges.link], step)
        has = sources & (step >= 0)
        if self.any_stats:
            self._stats(k, edges, sources, has, step)
        used = has
        if self.max_age is not None:
            used = used & (k - step <= self.max_age)
        safe = np.maximum(step, 0)
        finite = self.pub_finite[send] if not self.any_held else np.where(
            self.link_ideal[edges.link], self.pub_finite[send], self.hist_finite[safe, send])  # fmt: skip
        refused_edges = used & ~finite
        refused = np.bincount(recv[refused_edges], minlength=self.graphs.L) if refused_edges.any() else None
        used = used & finite
        if not self.any_held:
            y = self.pub_y[send]
        else:
            y = np.where(self.link_ideal[edges.link][:, None], self.pub_y[send], self.record.y[safe, send])
            if self.any_noisy:
                noisy = self.link_noisy[edges.link]
                y = np.where(noisy[:, None], self.noisy_y[edges.link], y)  # type: ignore[index]
        plan = has_plan = None
        if self.plan_length is not None:
            if not self.any_held:
                plan, has_plan = self.pub_plan[send], self.pub_has_plan[send]
            else:
                ideal = self.link_ideal[edges.link]
                plan = np.where(ideal[:, None, None], self.pub_plan[send], self.hist_plan[safe, send])
                has_plan = np.where(ideal, self.pub_has_plan[send], self.hist_has_plan[safe, send])
        return Heard(edges, used, y, plan, has_plan, refused)

    def _update(self, k: int, edges: GraphLinks, ask: np.ndarray) -> None:
        """Bring the links the receivers ask at ``k`` up to date (newest arrived message, as the bus does)."""
        link = edges.link[ask]
        if not link.size:
            return
        send = edges.sender[ask]
        s = k - self.link_delay[link]
        held = self.link_step[link]
        todo = s > held
        alive = self.record.alive
        graphs = self.graphs
        while todo.any():
            idx = np.flatnonzero(todo)
            li, si, ss = link[idx], send[idx], s[idx]
            ok = alive[ss, si]  # the sender published at ss
            lossy = ok & self.link_lossy[li]
            for j in np.flatnonzero(lossy):
                e = int(li[j])
                bus = self.buses[int(graphs.run[e])]
                ok[j] = bus.arrives(int(graphs.local_sender[e]), int(graphs.local_receiver[e]), int(ss[j]))
            if ok.any():
                won, steps_won = li[ok], ss[ok]
                self.link_step[won] = steps_won
                if self.any_noisy:
                    self._measure(won, steps_won)
            todo[idx[ok]] = False
            s[idx[~ok]] -= 1
            todo &= s > held

    def _measure(self, links: np.ndarray, steps: np.ndarray) -> None:
        """Store the receivers' noisy measurement of the messages their links now hold (noisy channels)."""
        graphs, rec = self.graphs, self.record
        for e, s in zip(links.tolist(), steps.tolist()):
            if not self.link_noisy[e]:
                continue
            j = int(graphs.sender[e])
            msg = StateMessage.from_arrays(int(graphs.local_sender[e]), s, rec.x[s, j],
                                           output=None if self.output_is_state else rec.y[s, j])  # fmt: skip
            seen = self.buses[int(graphs.run[e])].measure(int(graphs.local_receiver[e]), msg)
            self.noisy_y[e] = seen.output_array  # type: ignore[index]

    def _stats(self, k: int, edges: GraphLinks, sources: np.ndarray, has: np.ndarray, step: np.ndarray) -> None:
        """Record the bus's statistics of step ``k`` for the receivers of runs with ``Channel(stats=True)``."""
        on = sources & self.row_stats[edges.receiver]
        rec = self.record
        recv, lsend = edges.receiver[on], self.graphs.local_sender[edges.link[on]]
        got, st = has[on], step[on]
        rec.age[k, recv, lsend] = np.where(got, (k - st).astype(float), np.inf)
        before = self.given[edges.link[on]]
        rec.fresh[k, recv, lsend] = np.where(got & ((before < 0) | (st > before)), 1.0, 0.0)
        self.given[edges.link[on][got]] = st[got]
