"""Progress on stderr for the long phases of a command (identify, simulate's PID grid, ...).

On a terminal a counted phase gets a tqdm bar. Off a terminal (a pipe, a log file, CI) there are
no bars and no carriage returns: one line when a phase starts, and for a counted phase a line
each time another tenth of it is done (``identify: fitting: 30 % (3/10)``).
"""

from __future__ import annotations

import sys
from types import TracebackType
from typing import Any, TextIO

#: Set by ``mrba-tune --quiet``: every Progress made without an explicit ``quiet`` is silent.
QUIET = False


class Progress:
    """A line per phase, a bar (terminal) or a line per ~10 % (off a terminal) per counted phase.

    ``prefix`` is the command name (``"identify"``); ``stream`` defaults to ``sys.stderr``;
    ``quiet`` prints nothing (default: the command line's ``--quiet``, :data:`QUIET`). Use
    :meth:`phase` to start a phase (with ``total`` steps to count it) and :meth:`update` as
    steps finish; :meth:`close` (or leaving a ``with`` block) ends the current bar.
    """

    def __init__(
        self, prefix: str, stream: TextIO | None = None, quiet: bool | None = None
    ) -> None:
        self.prefix = prefix
        self.stream: Any = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.terminal = bool(isatty()) if callable(isatty) else False
        self.quiet = QUIET if quiet is None else quiet
        self._bar: Any = None
        self._text = ""
        self._total = 0
        self._done = 0
        self._tenths = 0

    def phase(self, text: str, total: int | None = None) -> None:
        """Start a phase: its bar (terminal, counted phase) or its line."""
        self.close()
        self._text, self._total, self._done, self._tenths = text, int(total or 0), 0, 0
        if self.quiet:
            return
        if self.terminal and self._total:
            from tqdm import tqdm

            self._bar = tqdm(
                total=self._total, desc=f"{self.prefix}: {text}", file=self.stream, leave=True
            )
        else:
            self._line(text)

    def update(self, n: int = 1) -> None:
        """``n`` more steps of the current phase are done."""
        self._done += int(n)
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.update(n)
            return
        if self._total <= 0:
            return
        tenths = min(10, (10 * self._done) // self._total)
        if tenths > self._tenths:
            self._tenths = tenths
            shown = min(self._done, self._total)
            self._line(f"{self._text}: {10 * tenths} % ({shown}/{self._total})")

    def close(self) -> None:
        """End the current bar (off a terminal there is nothing to end)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def _line(self, text: str) -> None:
        print(f"{self.prefix}: {text}", file=self.stream, flush=True)
