"""Progress that suits its output: a live bar on a terminal, whole lines every few seconds on a file or a pipe."""

from __future__ import annotations

import io

import pytest

from gcs.core import progress
from gcs.core.progress import PLAIN_INTERVAL, progress_bar, status_line


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture
def clock(monkeypatch) -> Clock:
    clock = Clock()
    monkeypatch.setattr(progress.time, "monotonic", clock)
    return clock


def test_a_file_gets_one_line_per_interval_and_the_final_state(clock):
    """100 updates over 30 s of (fake) time: the first line, one at most every PLAIN_INTERVAL s, and the last."""
    out = io.StringIO()
    with progress_bar(out, total=100, desc="flying", mininterval=0) as bar:
        for _ in range(100):
            clock.now += 0.3
            bar.update()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()
    assert 2 <= len(lines) <= 2 + 30 / PLAIN_INTERVAL
    assert lines[0].startswith("flying") and "100/100" in lines[-1]
    assert len(set(lines)) == len(lines)  # no state written twice


def test_a_terminal_gets_a_live_bar(clock):
    out = Terminal()
    with progress_bar(out, total=10, desc="flying", mininterval=0) as bar:
        for _ in range(10):
            bar.update()
    assert out.getvalue().count("\r") >= 10  # redrawn in place, once per update


def test_a_status_line_writes_its_text_alone(clock):
    out = io.StringIO()
    with status_line("waiting", file=out) as line:
        clock.now += PLAIN_INTERVAL
        line.set_description_str("waiting for the fleet: 2/4 vehicles ready")
        line.set_description_str("waiting for the fleet: 4/4 vehicles ready")
    assert out.getvalue().splitlines() == ["waiting", "waiting for the fleet: 2/4 vehicles ready",
                                           "waiting for the fleet: 4/4 vehicles ready"]
