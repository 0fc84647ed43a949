"""Progress on stderr: a live rich display on a terminal, a line every few seconds otherwise."""

from __future__ import annotations

import sys
import time

from rich.console import Console


class Reporter:
    """Callable ``reporter(stage, info)`` for the protocols; ``format`` turns info into text."""

    def __init__(self, format, quiet: bool = False, interval: float = 10.0):
        self.console = Console(stderr=True)
        self.format = format
        self.quiet = quiet
        self.interval = interval
        self._last = 0.0
        self._status = None
        self._live = self.console.is_terminal and not quiet

    def __enter__(self):
        if self._live:
            self._status = self.console.status("starting", spinner="dots")
            self._status.__enter__()
        return self

    def __exit__(self, *exc):
        if self._status is not None:
            self._status.__exit__(*exc)
        return False

    def __call__(self, stage: str, info: dict) -> None:
        if self.quiet:
            return
        text = self.format(stage, info)
        if self._status is not None:
            self._status.update(text)
            return
        now = time.monotonic()
        if now - self._last >= self.interval:
            self._last = now
            print(text, file=sys.stderr, flush=True)

    def message(self, text: str) -> None:
        if not self.quiet:
            self.console.print(text, highlight=False)
