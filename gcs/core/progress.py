"""Progress that suits where it is written: a live bar on a terminal, one plain line every few seconds elsewhere.

A bar redrawn with carriage returns is right for a person at a terminal and wrong for a log file
or a pipe, which would keep every redraw. Every long task of the project shows its progress through
:func:`progress_bar`, so that both kinds of output get what they can read.
"""

from __future__ import annotations

import re
import sys
import time
from typing import IO, Any

from tqdm import tqdm

PLAIN_INTERVAL = 5.0  # s between two lines of progress written to a file or a pipe
PLAIN_WIDTH = 120  # characters of such a line
_ESCAPE = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


class PlainLines:
    """A stream for tqdm that turns its redraws into whole lines: the first, then at most one per ``interval``,
    and the last state when the bar closes."""

    def __init__(self, stream: IO[str], interval: float = PLAIN_INTERVAL):
        self.stream = stream
        self.interval = interval
        self._pending = ""  # the newest state not yet written
        self._written = ""
        self._last = -float("inf")

    def write(self, text: str) -> None:
        closing = "\n" in text
        state = _ESCAPE.sub("", text).replace("\r", "").replace("\n", "").strip()
        if state:
            self._pending = state
        now = time.monotonic()
        if self._pending and self._pending != self._written and (closing or now - self._last >= self.interval):
            self.stream.write(self._pending + "\n")
            self.stream.flush()
            self._written, self._last = self._pending, now

    def flush(self) -> None:
        self.stream.flush()


def is_terminal(stream: IO[str]) -> bool:
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def progress_bar(file: IO[str] | None = None, **options: Any) -> tqdm:
    """A tqdm bar on ``file`` (default standard error): live on a terminal, plain lines every
    :data:`PLAIN_INTERVAL` seconds on anything else. ``options`` are tqdm's."""
    file = sys.stderr if file is None else file
    if is_terminal(file):
        return tqdm(file=file, **options)
    options.setdefault("ncols", PLAIN_WIDTH)
    return tqdm(file=PlainLines(file), ascii=True, dynamic_ncols=False, **options)


def status_line(description: str = "", file: IO[str] | None = None, **options: Any) -> tqdm:
    """One line of text that changes as a task goes on (:meth:`tqdm.set_description_str`), with no bar."""
    return progress_bar(file, desc=description, bar_format="{desc}", **options)
