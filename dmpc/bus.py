"""In-process message exchange between agents.

Agents never read each other's objects: each publishes a
:class:`~dmpc.messages.StateMessage` and receives the newest message of each
of its in-neighbours.  A :class:`Channel` can make links lossy and delayed.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .messages import StateMessage
from .validation import positive_int


@dataclass(frozen=True)
class Channel:
    """Per-link loss and delay model for the in-process bus.

    Parameters
    ----------
    loss : float
        Probability in ``[0, 1)`` that a message on a link is lost.
    delay : int
        Delivery delay in steps (>= 0): a message sent at step ``k`` arrives at ``k + delay``.
    seed : int
        Seed of the loss draws (reproducible).
    """

    loss: float = 0.0
    delay: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        from .errors import ParameterError

        if not (0.0 <= float(self.loss) < 1.0):
            raise ParameterError(f"loss must be in [0, 1), got {self.loss}")
        positive_int("delay", self.delay, minimum=0)

    def describe(self) -> dict[str, float | int]:
        """Return a JSON-able description."""
        return {"loss": float(self.loss), "delay": int(self.delay), "seed": int(self.seed)}


class InProcessBus:
    """Holds published messages and delivers, per receiver, the newest one from each source.

    With a :class:`Channel`, each (sender, receiver) link keeps the newest
    message that has arrived over it; lost messages never arrive.
    """

    def __init__(self, channel: Channel | None = None):
        self.channel = channel
        self._rng = np.random.default_rng(None if channel is None else channel.seed)
        self._sent: list[StateMessage] = []
        self._latest: dict[int, StateMessage] = {}
        self._links: dict[tuple[int, int], StateMessage] = {}

    def publish(self, message: StateMessage) -> None:
        """Publish ``message`` from its sender."""
        self._sent.append(message)
        self._latest[message.agent] = message

    def inbox(self, receiver: int, sources: Iterable[int], step: int) -> dict[int, StateMessage]:
        """Return the newest message from each of ``sources`` available to ``receiver`` at ``step``."""
        if self.channel is None:
            return {j: self._latest[j] for j in sources if j in self._latest}
        out: dict[int, StateMessage] = {}
        for j in sources:
            self._deliver(receiver, j, step)
            if (receiver, j) in self._links:
                out[j] = self._links[(receiver, j)]
        return out

    def _deliver(self, receiver: int, source: int, step: int) -> None:
        # Messages from `source` sent early enough to have arrived by `step`, newest first.
        ch = self.channel
        if ch is None:
            return
        for msg in reversed(self._sent):
            if msg.agent != source or msg.step + ch.delay > step:
                continue
            current = self._links.get((receiver, source))
            if current is not None and current.step >= msg.step:
                return
            # Each (message, receiver) pair is a fresh, reproducible Bernoulli draw.
            draw = np.random.default_rng([ch.seed, msg.agent + 1, msg.step, receiver + 1]).random()
            if draw >= ch.loss:
                self._links[(receiver, source)] = msg
                return
