r"""Progress on a pipe: the command line's progress bars as one plain line at a modest rate.

A tqdm bar redraws itself in place (``"\r"`` and the new state, ten times a second); into a
file or a pipe that is one ever-growing line.  :func:`pipe_lines` puts a :class:`PipeLines`
stream in front of ``sys.stderr`` for the length of a command: every other write passes
through as it comes, and the redraws of a bar become one line every :data:`PIPE_INTERVAL`
seconds (and the bar's last state, when it is left on screen), with the bar's blocks left out::

    simulate: 45% 45/100 [00:10<00:12, 4.50it/s]

``dmpc run`` uses it when its standard error is not a terminal (``--progress`` and
``--no-progress`` say otherwise); ``dmpc fleet up`` prints its own line every 2 s.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
import time
from collections.abc import Callable, Iterator
from typing import TextIO

__all__ = ["PIPE_INTERVAL", "PipeLines", "pipe_lines"]

#: Seconds between two progress lines on a pipe.
PIPE_INTERVAL = 10.0

_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
_BAR = re.compile(r"\|[^|]*\|\s*")  # tqdm's "|####      |" between the percentage and the counts


class PipeLines(io.TextIOBase):
    r"""A text stream that turns in-place redraws (``"\r..."``) into one line every ``interval`` seconds.

    Parameters
    ----------
    stream : TextIO
        Where the lines go (the real standard error).
    interval : float
        Seconds between two lines of a redrawn status (the first one after ``interval``).
    clock : callable
        Monotonic clock in seconds (:func:`time.monotonic`).
    """

    def __init__(self, stream: TextIO, interval: float = PIPE_INTERVAL,
                 clock: Callable[[], float] = time.monotonic) -> None:  # fmt: skip
        super().__init__()
        self.stream, self.interval, self.clock = stream, float(interval), clock
        self._line = ""  # what the current line holds so far
        self._redrawn = False  # whether the current line was started by "\r" (a status, not text)
        self._last_emit = clock()
        self._last_text = ""
        #: Progress lines written (statuses, not the text passed through).
        self.lines = 0

    def writable(self) -> bool:
        """Return ``True``."""
        return True

    def isatty(self) -> bool:
        """Return ``False``: this is a pipe's stream, whatever the bars make of it."""
        return False

    def fileno(self) -> int:
        """Return the file descriptor of the stream behind (for ``faulthandler`` and child processes)."""
        return self.stream.fileno()

    def write(self, s: str) -> int:
        """Pass text through; keep a redrawn status and write it when ``interval`` has passed."""
        text = _ANSI.sub("", str(s))
        if self._redrawn and not text.startswith("\r") and text.strip("\n"):
            # text over a status (a warning while a bar runs): the text goes on its own line
            self._status(final=False)
            self._line, self._redrawn = "", False
        for i, part in enumerate(text.split("\r")):
            if i:  # a "\r": the status on the line so far is replaced
                self._status(final=False)
                self._line, self._redrawn = "", True
            *done, rest = part.split("\n")
            for chunk in done:
                self._line += chunk
                if self._redrawn:
                    self._status(final=True)  # a bar left on screen: its last state
                else:
                    self.stream.write(self._line + "\n")
                self._line, self._redrawn = "", False
            self._line += rest
        if not self._redrawn and self._line:  # plain text without its newline yet: do not hold it
            self.stream.write(self._line)
            self._line = ""
        return len(s)

    def _status(self, *, final: bool) -> None:
        text = " ".join(_BAR.sub(" ", self._line).split())
        if not text or text == self._last_text:
            return
        now = self.clock()
        if final or now - self._last_emit >= self.interval:
            self.stream.write(text + "\n")
            self.stream.flush()
            self._last_emit, self._last_text = now, text
            self.lines += 1

    def flush(self) -> None:
        """Flush the stream behind."""
        self.stream.flush()


@contextlib.contextmanager
def pipe_lines(interval: float | None = None) -> Iterator[PipeLines]:
    """Put a :class:`PipeLines` in front of ``sys.stderr`` until the block ends.

    Parameters
    ----------
    interval : float, optional
        Seconds between two progress lines (default :data:`PIPE_INTERVAL`).
    """
    real = sys.stderr
    lines = PipeLines(real, PIPE_INTERVAL if interval is None else interval)
    sys.stderr = lines
    try:
        yield lines
    finally:
        sys.stderr = real
        real.flush()
