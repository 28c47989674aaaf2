"""The message agents exchange: an explicit, serialisable record.

The same record travels through the in-process bus of the simulator and,
serialised with :meth:`StateMessage.to_bytes`, over a network middleware.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Agent id used by the leader (agents are 0..N-1).
LEADER = -1


@dataclass(frozen=True)
class StateMessage:
    """State broadcast by one agent at one step.

    Attributes
    ----------
    agent : int
        Sender id (``LEADER`` for the leader).
    step : int
        Step ``k`` at which ``state`` was sampled.
    state : tuple of float
        ``x(k)``, length ``n``.
    plan : tuple of tuple of float, optional
        Predicted states ``x(k+1..k+Hp)`` of the sender, shape (Hp, n).
    time : float
        Simulation (or wall) time of the sample, in seconds.
    """

    agent: int
    step: int
    state: tuple[float, ...]
    plan: tuple[tuple[float, ...], ...] | None = None
    time: float = 0.0

    @classmethod
    def from_arrays(
        cls, agent: int, step: int, state: np.ndarray, plan: np.ndarray | None = None, time: float = 0.0
    ) -> StateMessage:
        """Build a message from numpy arrays ``state`` (n,) and ``plan`` (Hp, n)."""
        p = None if plan is None else tuple(tuple(float(v) for v in row) for row in np.asarray(plan))
        return cls(int(agent), int(step), tuple(float(v) for v in np.asarray(state).reshape(-1)), p, float(time))

    @property
    def state_array(self) -> np.ndarray:
        """``state`` as an array of shape (n,)."""
        return np.array(self.state, dtype=float)

    @property
    def plan_array(self) -> np.ndarray | None:
        """``plan`` as an array of shape (Hp, n), or ``None``."""
        return None if self.plan is None else np.array(self.plan, dtype=float)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-able dict."""
        return {"agent": self.agent, "step": self.step, "state": list(self.state),
                "plan": None if self.plan is None else [list(r) for r in self.plan], "time": self.time}  # fmt: skip

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StateMessage:
        """Inverse of :meth:`to_dict`."""
        plan = data.get("plan")
        return cls(int(data["agent"]), int(data["step"]), tuple(float(v) for v in data["state"]),
                   None if plan is None else tuple(tuple(float(v) for v in r) for r in plan),
                   float(data.get("time", 0.0)))  # fmt: skip

    def to_bytes(self) -> bytes:
        """Serialise to UTF-8 JSON."""
        return json.dumps(self.to_dict(), separators=(",", ":")).encode()

    @classmethod
    def from_bytes(cls, payload: bytes) -> StateMessage:
        """Inverse of :meth:`to_bytes`."""
        return cls.from_dict(json.loads(payload.decode()))
