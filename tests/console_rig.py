"""The console's browser tests' own parts: Debian's Chromium driven by Playwright (the ``browser`` fixture, one per
module, offered by tests/conftest.py) and :class:`Console`, one tab on the console with every error it logged."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).parents[1]
CHROMIUM = Path(os.environ.get("GCS_TEST_CHROMIUM", "/usr/bin/chromium"))
ARTIFACTS = ROOT / "out" / "console"
VIEWPORT = {"width": 1280, "height": 720}
needs_chromium = pytest.mark.skipif(not CHROMIUM.is_file(), reason=f"no browser at {CHROMIUM}: `make test` installs "
                                    "Debian's chromium as root (apt-get install chromium)")


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium for the module's tests (tests/conftest.py offers it to every module)."""
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="playwright is not installed (pip install -e '.[dev]')")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox"])  # root in CI: no sandbox
        yield b
        b.close()


class Console:
    """One tab on the console, with every console error and uncaught exception it produced."""

    def __init__(self, browser, url: str, context=None):
        self.context = context or browser.new_context(viewport=VIEWPORT, accept_downloads=True)
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))
        self.page.goto(url)

    def shot(self, name: str, full: bool = False) -> None:
        self.page.screenshot(path=str(ARTIFACTS / name), full_page=full)

    def state(self) -> str:
        return self.page.inner_text("#d-state")

    def wait_state(self, states: set[str], timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if (s := self.state()) in states:
                return s
            self.page.wait_for_timeout(250)
        raise AssertionError(f"the console did not show {states} within {timeout} s (shows {self.state()}, "
                             f"{self.page.inner_text('#d-phase')}: {self.page.inner_text('#d-reason')})")

    def columns(self, *fields: str) -> list[tuple]:
        """(sysid, text, ...) of columns of the fleet table, the rows shown, in the order shown, read at once."""
        return [(int(sysid), *texts) for sysid, *texts in self.page.evaluate(
            """(fields) => [...document.querySelectorAll('#fleet-table tbody tr')].filter((tr) => !tr.hidden)
               .map((tr) => [tr.dataset.sysid,
                             ...fields.map((f) => tr.querySelector(`[data-field=${f}]`).textContent)])""",
            list(fields))]

    def column(self, field: str) -> list[tuple[int, str]]:
        return self.columns(field)

    def positions(self) -> dict[int, np.ndarray]:
        """Every vehicle's world position as the operator reads it in the fleet table."""
        return {sysid: np.array([float(x) for x in text.split(",")])
                for sysid, text in self.column("pos") if text != "-"}

    def wait_positions(self, count: int, timeout: float) -> dict[int, np.ndarray]:
        """The positions once ``count`` vehicles show one: each row fills with its vehicle's first telemetry, which
        can come after the console's own link is up."""
        deadline = time.monotonic() + timeout
        while len(shown := self.positions()) < count and time.monotonic() < deadline:
            self.page.wait_for_timeout(250)
        return shown

    def upload(self, path: Path | None = None, text: str | None = None, land: bool = False) -> None:
        if path is not None:
            self.page.set_input_files("#file", str(path))  # the file picker, as an operator would
            self.page.wait_for_function("document.getElementById('doc').value.length > 0")
        else:
            self.page.fill("#doc", text)
        if land:
            self.page.check("#land")
        self.page.click("#upload-btn")

    def uploaded_id(self) -> str:
        # a fresh station answers its first upload within a second on a quiet machine; 30 s leaves room for a slow
        # machine whose cores are all busy, where the niced request worker gets little CPU
        self.page.wait_for_selector("#errors [role=status]", timeout=30_000)
        return re.search(r"mission (\S+) \(", self.page.inner_text("#errors [role=status]")).group(1)

    def frame_times(self, seconds: float) -> np.ndarray:
        self.page.evaluate("window.gcsConsole.resetFrameTimes()")
        self.page.wait_for_timeout(seconds * 1000)
        return np.array(self.page.evaluate("window.gcsConsole.frameTimes()"))

    def close(self) -> None:
        self.context.close()
