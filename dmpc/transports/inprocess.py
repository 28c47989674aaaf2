"""In-process message exchange between agents, with an optional lossy, delayed, bursty and noisy channel.

Agents never read each other's objects: each publishes a
:class:`~dmpc.messages.StateMessage` and receives the newest message of each
of its in-neighbours.  A :class:`Channel` models the links between agents:

- **delay**: a message sent at step ``k`` arrives at ``k + delay``;
- **loss**: each (message, receiver) pair is lost with probability ``loss``
  (independent Bernoulli draws), or, with **bursts**, with a probability set by
  the state of a Gilbert-Elliott two-state Markov chain run per directed link;
- **measurement noise**: the receiver sees the states a message carries plus
  zero-mean Gaussian noise (one draw per message and receiver); the sender's
  own state is exact;
- **statistics** (opt-in): per receiver and step, the age of each neighbour's
  message used and whether it arrived since the previous collection, recorded
  by the loop into ``result.extras``.

The leader's messages (an external reference) are delivered exactly.  Every
random draw is a function of ``(seed, sender, receiver, step)`` only, so a
run does not depend on the order in which receivers collect.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError, ParameterTypeError
from ..messages import LEADER, StateMessage
from ..validation import flag, numbers, positive_int

__all__ = ["Channel", "InProcessBus", "check_channel"]


def check_channel(channel: object) -> Channel | None:
    """Return ``channel`` when it is a :class:`Channel` or ``None``; a :class:`ParameterTypeError` otherwise."""
    if channel is not None and not isinstance(channel, Channel):
        raise ParameterTypeError(f"channel must be a dmpc.Channel, got {type(channel).__name__}")
    return channel


#: Last word of the seed of each link's Gilbert-Elliott chain and of each measurement-noise draw.  The
#: loss draws are seeded with four words ``[seed, sender + 1, step, receiver + 1]``; these five-word seeds
#: end in a non-zero tag, so no seed of one kind equals a seed of another.
_CHAIN_TAG = 0x47453031  # "GE01"
_NOISE_TAG = 0x4E4F4953  # "NOIS"
#: Steps of a link's Gilbert-Elliott chain drawn at a time.
_BLOCK = 256


def _probability(name: str, value: object, *, low_open: bool = False, high_open: bool = False) -> float:
    """Validate a probability in ``[0, 1]`` (``(0`` / ``1)`` when the bound is open)."""
    lo, hi = ("(" if low_open else "["), (")" if high_open else "]")
    if isinstance(value, (str, bytes, bool, np.bool_)):
        raise ParameterTypeError(f"{name} must be a number in {lo}0, 1{hi}, got {value!r}")
    try:
        p = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        raise ParameterTypeError(f"{name} must be a number in {lo}0, 1{hi}, got {value!r}") from None
    if not (0.0 <= p <= 1.0) or (low_open and p == 0.0) or (high_open and p == 1.0):
        raise ParameterError(f"{name} must be in {lo}0, 1{hi}, got {value!r}")
    return p


@dataclass(frozen=True)
class Channel:
    """Per-link loss, burst, delay and measurement-noise model for the in-process bus.

    With the parameters after ``seed`` at their defaults, ``Channel(loss,
    delay, seed)`` is the independent-loss, fixed-delay channel it has always
    been: the same draws, the same deliveries, bit for bit.

    Parameters
    ----------
    loss : float
        Probability in ``[0, 1)`` that a message on a link is lost (in the
        chain's *good* state when bursts are on).
    delay : int
        Delivery delay in steps (>= 0): a message sent at step ``k`` arrives at ``k + delay``.
    seed : int
        Seed (>= 0) of every draw: losses, link chains, measurement noise.
    burst_enter : float
        Gilbert-Elliott chain: probability in ``[0, 1]`` per step that a link
        in the good state turns bad (``0``, the default: no bursts).  The
        mean sojourn in the good state is ``1 / burst_enter`` steps.
    burst_exit : float
        Probability in ``(0, 1]`` per step that a bad link turns good again;
        the mean burst (sojourn in the bad state) is ``1 / burst_exit`` steps.
    burst_loss : float
        Loss probability in ``[0, 1]`` in the bad state (``1``: Gilbert's
        model, every message of a burst is lost).
    noise : float or sequence of float
        Standard deviation (state units, >= 0) of the Gaussian measurement
        noise a receiver adds to the state of each message it receives: a
        scalar, or one value per state component (length ``n`` of the
        senders).  A message that also carries a separate output (``p``
        values) gets noise on it too: a scalar ``noise``, or a vector of
        length ``p``.  Plans (predictions) are not measurements and stay exact.
    stats : bool
        Record per-step communication statistics (:meth:`InProcessBus.stats`);
        off by default, so large teams pay nothing.

    Notes
    -----
    Each directed link ``j -> i`` runs its own chain over the sender's steps,
    started from its stationary distribution: ``P(bad) = burst_enter /
    (burst_enter + burst_exit)``.  The message of step ``k`` is lost with
    probability ``loss`` if the link is good at ``k`` and ``burst_loss`` if it
    is bad, with the same uniform draw as without bursts.  The average loss is
    :attr:`mean_loss`.
    """

    loss: float = 0.0
    delay: int = 0
    seed: int = 0
    burst_enter: float = 0.0
    burst_exit: float = 1.0
    burst_loss: float = 1.0
    noise: float | tuple[float, ...] = 0.0
    stats: bool = False

    def __post_init__(self) -> None:
        _probability("loss", self.loss, high_open=True)
        positive_int("delay", self.delay, minimum=0)
        positive_int("seed", self.seed, minimum=0)
        _probability("burst_enter", self.burst_enter)
        _probability("burst_exit", self.burst_exit, low_open=True)
        _probability("burst_loss", self.burst_loss)
        noise = numbers("noise", self.noise, "() or (n,)")
        if noise.ndim > 1 or noise.size == 0 or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ParameterError(
                f"noise must be a standard deviation >= 0 (a scalar or one per state component), got {self.noise!r}"
            )
        object.__setattr__(self, "noise", float(noise) if noise.ndim == 0 else tuple(float(v) for v in noise))
        flag("stats", self.stats)

    # ------------------------------------------------------------------ derived quantities
    @property
    def bursty(self) -> bool:
        """Whether the links run a Gilbert-Elliott chain (``burst_enter > 0``)."""
        return float(self.burst_enter) > 0.0

    @property
    def noisy(self) -> bool:
        """Whether receivers add measurement noise."""
        return bool(np.any(np.asarray(self.noise) > 0.0))

    @property
    def ideal(self) -> bool:
        """Whether every message arrives at once and exactly (no loss, delay, bursts or noise)."""
        return float(self.loss) == 0.0 and int(self.delay) == 0 and not self.bursty and not self.noisy

    @property
    def stationary_bad(self) -> float:
        """Stationary probability that a link is in the bad state (0 without bursts)."""
        if not self.bursty:
            return 0.0
        return float(self.burst_enter) / (float(self.burst_enter) + float(self.burst_exit))

    @property
    def mean_burst(self) -> float:
        """Mean sojourn in the bad state, steps (``1 / burst_exit``)."""
        return 1.0 / float(self.burst_exit)

    @property
    def mean_gap(self) -> float:
        """Mean sojourn in the good state, steps (``1 / burst_enter``; ``inf`` without bursts)."""
        return 1.0 / float(self.burst_enter) if self.bursty else float("inf")

    @property
    def mean_loss(self) -> float:
        """Long-run share of lost messages on a link: ``(1 - P(bad)) loss + P(bad) burst_loss``."""
        bad = self.stationary_bad
        return (1.0 - bad) * float(self.loss) + bad * float(self.burst_loss)

    def describe(self) -> dict[str, Any]:
        """Return a JSON-able description (``loss``, ``delay``, ``seed``; the other parameters when not default)."""
        out: dict[str, Any] = {"loss": float(self.loss), "delay": int(self.delay), "seed": int(self.seed)}
        if self.bursty:
            out.update(burst_enter=float(self.burst_enter), burst_exit=float(self.burst_exit),
                       burst_loss=float(self.burst_loss), mean_loss=self.mean_loss)  # fmt: skip
        if self.noisy:
            out["noise"] = self.noise if isinstance(self.noise, float) else list(self.noise)
        if self.stats:
            out["stats"] = True
        return out


class _LinkChain:
    """The Gilbert-Elliott state of one directed link over the sender's steps, drawn lazily in blocks.

    The chain is a function of ``(seed, sender, receiver)`` only: it is drawn in
    step order from its own generator, whichever receiver asks first.
    """

    __slots__ = ("bad", "enter", "exit", "rng")

    def __init__(self, channel: Channel, sender: int, receiver: int):
        self.rng = np.random.default_rng([int(channel.seed), sender + 1, receiver + 1, 1, _CHAIN_TAG])
        self.enter, self.exit = float(channel.burst_enter), float(channel.burst_exit)
        self.bad = np.zeros(0, dtype=bool)
        first = self.rng.random() < channel.stationary_bad
        self._extend(first)

    def _extend(self, start: bool | None = None) -> None:
        draws = self.rng.random(_BLOCK)
        out = np.empty(_BLOCK, dtype=bool)
        state = bool(self.bad[-1]) if start is None else bool(start)
        for s in range(_BLOCK):
            if s > 0 or start is None:
                state = draws[s] >= self.exit if state else draws[s] < self.enter
            out[s] = state
        self.bad = np.concatenate([self.bad, out])

    def state(self, step: int) -> bool:
        """Whether the link is bad at ``step`` (>= 0)."""
        while step >= self.bad.shape[0]:
            self._extend()
        return bool(self.bad[step])


class InProcessBus:
    """Holds published messages and delivers, per receiver, the newest one from each source.

    With a :class:`Channel`, each (sender, receiver) link keeps the newest
    message that has arrived over it; lost messages never arrive.  Each
    (message, receiver) pair is one reproducible uniform draw (and each link one
    reproducible Gilbert-Elliott chain), so a run does not depend on the order
    in which receivers ask.

    Parameters
    ----------
    channel : Channel, optional
        Link model; ideal links (every message arrives at once) by default.
    N : int, optional
        Team size: the length of the per-neighbour statistics (when
        ``channel.stats``).  Learned from the first messages when not given
        (:func:`dmpc.simulate` gives it).
    """

    def __init__(self, channel: Channel | None = None, N: int | None = None):
        self.channel = check_channel(channel)
        self.N = None if N is None else positive_int("N", N)
        self._latest: dict[int, StateMessage] = {}
        self._history: dict[int, dict[int, StateMessage]] = {}
        self._links: dict[tuple[int, int], StateMessage] = {}
        self._chains: dict[tuple[int, int], _LinkChain] = {}
        self._noisy: dict[tuple[int, int], tuple[StateMessage, StateMessage]] = {}
        self._record = channel is not None and bool(channel.stats)
        self._stats: dict[int, dict[str, Any]] = {}
        self._given: dict[tuple[int, int], int] = {}

    def publish(self, message: StateMessage) -> None:
        """Publish ``message`` from its sender."""
        self._latest[message.agent] = message
        if self.channel is not None and message.agent != LEADER:
            self._history.setdefault(message.agent, {})[message.step] = message

    def collect(self, receiver: int, sources: Iterable[int], step: int) -> dict[int, StateMessage]:
        """Return the newest message from each of ``sources`` available to ``receiver`` at ``step``.

        Parameters
        ----------
        receiver : int
            The receiving agent.
        sources : iterable of int
            Agents to hear from (:data:`~dmpc.messages.LEADER` for the leader).
        step : int
            The step ``k`` of the collection.

        Returns
        -------
        dict of int to StateMessage
            The message each source's link holds at ``k`` (with the receiver's
            measurement noise on its states); sources whose link holds nothing
            yet are missing.
        """
        if self.channel is None:
            latest = self._latest
            return {j: latest[j] for j in sources if j in latest}
        sources = list(sources)
        out: dict[int, StateMessage] = {}
        for j in sources:
            if j == LEADER:
                if LEADER in self._latest:
                    out[j] = self._latest[LEADER]
                continue
            msg = self._deliver(receiver, j, step)
            if msg is not None:
                out[j] = self._measured(receiver, msg) if self.channel.noisy else msg
        if self._record:
            self._stats[int(receiver)] = self._collect_stats(receiver, sources, step, out)
        return out

    # ------------------------------------------------------------------ the link model
    def link_bad(self, sender: int, receiver: int, step: int) -> bool:
        """Whether the link ``sender -> receiver`` is in the bad (burst) state at the sender's ``step``."""
        ch = self.channel
        if ch is None or not ch.bursty:
            return False
        chain = self._chains.get((sender, receiver))
        if chain is None:
            chain = self._chains[(sender, receiver)] = _LinkChain(ch, sender, receiver)
        return chain.state(step)

    def arrives(self, sender: int, receiver: int, step: int) -> bool:
        """Whether the message of ``sender`` sampled at ``step`` survives the link to ``receiver``.

        Deterministic in ``(channel.seed, sender, receiver, step)``; the
        message arrives ``channel.delay`` steps later.  Always ``True`` on
        ideal links.
        """
        ch = self.channel
        if ch is None:
            return True
        p = float(ch.burst_loss) if self.link_bad(sender, receiver, step) else float(ch.loss)
        if p <= 0.0:
            return True  # the draw is in [0, 1): it always survives (no need to make it)
        if p >= 1.0:
            return False
        return bool(np.random.default_rng([ch.seed, sender + 1, step, receiver + 1]).random() >= p)

    def _deliver(self, receiver: int, source: int, step: int) -> StateMessage | None:
        # Messages from `source` sent early enough to have arrived by `step`, newest first; the first
        # one that survives its loss draw and is newer than what the link holds becomes the link's message.
        ch = self.channel
        assert ch is not None
        current = self._links.get((receiver, source))
        oldest = -1 if current is None else current.step
        history = self._history.get(source, {})
        for s in range(step - ch.delay, oldest, -1):
            msg = history.get(s)
            if msg is None:
                continue
            if self.arrives(msg.agent, receiver, msg.step):
                self._links[(receiver, source)] = msg
                return msg
        return current

    def measure(self, receiver: int, message: StateMessage) -> StateMessage:
        """Return ``message`` as ``receiver`` measures it: with the receiver's noise draw, or unchanged.

        The draw is the one :meth:`collect` makes (a function of the seed, sender, step and receiver);
        the array engine (:mod:`dmpc.engine`) measures the messages its links deliver through it.
        """
        if self.channel is None or not self.channel.noisy:
            return message
        return self._measured(receiver, message)

    def _measured(self, receiver: int, msg: StateMessage) -> StateMessage:
        """``msg`` as ``receiver`` measures it: its state (and output) plus the receiver's noise draw."""
        seen = self._noisy.get((receiver, msg.agent))
        if seen is not None and seen[0] is msg:
            return seen[1]
        ch = self.channel
        assert ch is not None
        rng = np.random.default_rng([int(ch.seed), msg.agent + 1, msg.step, receiver + 1, _NOISE_TAG])
        state = self._noisy_vector(rng, msg.state, "state")
        output = None if msg.output is None else self._noisy_vector(rng, msg.output, "output")
        noisy = dataclasses.replace(msg, state=state, output=output)
        self._noisy[(receiver, msg.agent)] = (msg, noisy)
        return noisy

    def _noisy_vector(self, rng: np.random.Generator, values: tuple[float, ...], what: str) -> tuple[float, ...]:
        sigma = np.asarray(self.channel.noise, dtype=float)  # type: ignore[union-attr]
        if sigma.ndim == 1 and sigma.shape[0] != len(values):
            raise DimensionError(
                f"Channel.noise has {sigma.shape[0]} standard deviations, but a message's {what} has "
                f"{len(values)} components: give a scalar or one value per component"
            )
        x = np.asarray(values, dtype=float) + sigma * rng.standard_normal(len(values))
        return tuple(float(v) for v in x)

    # ------------------------------------------------------------------ statistics
    def _size(self, receiver: int, sources: list[int]) -> int:
        if self.N is None:
            ids = [int(receiver), *(j for j in sources if j != LEADER), *self._latest]
            self.N = max([i for i in ids if i != LEADER], default=-1) + 1
        return self.N

    def _collect_stats(self, receiver: int, sources: list[int], step: int,
                       got: dict[int, StateMessage]) -> dict[str, Any]:  # fmt: skip
        N = self._size(receiver, sources)
        age = np.full(N, np.nan)
        fresh = np.full(N, np.nan)
        out: dict[str, Any] = {}
        for j in sources:
            msg = got.get(j)
            if j == LEADER:
                out["leader_age"] = np.inf if msg is None else float(step - msg.step)
                continue
            if not 0 <= j < N:
                raise ParameterError(f"source {j} is outside the team of N = {N} agents; pass InProcessBus(N=)")
            if msg is None:
                age[j], fresh[j] = np.inf, 0.0
                continue
            age[j] = float(step - msg.step)
            before = self._given.get((receiver, j))
            fresh[j] = 1.0 if before is None or msg.step > before else 0.0
            self._given[(receiver, j)] = msg.step
        out["age_steps"] = age
        out["fresh"] = fresh
        return out

    @property
    def records_stats(self) -> bool:
        """Whether :meth:`stats` can return anything but ``{}``: only with ``Channel(stats=True)``."""
        return self._record

    def stats(self, receiver: int) -> dict[str, Any]:
        """Return what the last :meth:`collect` for ``receiver`` saw (consumed: ``{}`` until the next collect).

        Recorded only with ``Channel(stats=True)`` (``{}`` otherwise).  The loop
        stores each entry per step as ``result.extras[name]``, (steps, N, ...),
        NaN where the receiver did not collect.

        Returns
        -------
        dict
            ``age_steps`` (N,): ``k - step`` of the message of each source the
            link held at step ``k`` (``nan`` for agents that are not sources,
            ``inf`` when nothing had arrived yet); ``fresh`` (N,): ``1`` when
            that message arrived over the link since the receiver's previous
            collection (it carries new information), ``0`` when it is one
            already used (or nothing arrived), ``nan`` for non-sources;
            ``leader_age``: the leader message's age (only when the leader is a
            source).  The loop's ``max_age`` filter comes after: a message older
            than ``max_age`` is counted here but not used.
        """
        return self._stats.pop(int(receiver), {})

    def describe(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"type": "InProcessBus", "channel": None if self.channel is None else self.channel.describe()}
