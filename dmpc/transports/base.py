"""The :class:`Transport` contract between the loop and a message network."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Protocol, runtime_checkable

from ..messages import StateMessage

__all__ = ["Transport"]


@runtime_checkable
class Transport(Protocol):
    """Publishes messages and delivers, per receiver, the newest message of each source.

    ``collect`` may block (a synchronous network transport waits for the
    messages of step ``k``) and may return fewer sources than asked (lost,
    late or silent senders); the agent then decides with what it has.

    A transport may also say ``records_stats = False`` (an attribute, fixed for its life) when
    :meth:`stats` returns ``{}`` for every receiver: the loop then does not ask it each step.  Without the
    attribute, the loop asks.
    """

    def publish(self, message: StateMessage) -> None:
        """Send ``message`` from its sender to whoever listens."""
        ...

    def collect(self, receiver: int, sources: Iterable[int], step: int) -> dict[int, StateMessage]:
        """Return ``{source: newest usable message}`` for ``receiver`` at ``step``."""
        ...

    def stats(self, receiver: int) -> dict[str, Any]:
        """Statistics of the last :meth:`collect` for ``receiver`` (ages, waits), recorded per step."""
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-able description, stored as ``result.meta["transport"]``."""
        ...
