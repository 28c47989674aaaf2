"""Former home of the benchmark's QP capture, now :mod:`dmpc.bench.capture` (``QPRecorder`` is ``QPCapture``).

``dmpc.bench.recorder`` and ``QPRecorder`` keep working for one release, with a :class:`DeprecationWarning`:
"recorder" names the fleet member that writes a run's result (:mod:`dmpc.runtime.recorder`).
"""

from __future__ import annotations

import warnings

from . import capture as _capture
from .capture import QPCapture

__all__ = ["QPRecorder"]

warnings.warn("dmpc.bench.recorder moved to dmpc.bench.capture (QPRecorder is now QPCapture); the old path will be "
              "removed in a later release", DeprecationWarning, stacklevel=2)  # fmt: skip

#: The former name of :class:`~dmpc.bench.capture.QPCapture` (the same class).
QPRecorder = QPCapture


def __getattr__(name: str) -> object:
    return getattr(_capture, name)
