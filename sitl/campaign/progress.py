"""A small progress bar on stderr: runs done, failures, rate and time left.  On a terminal it redraws one
line; otherwise it writes a line at most every ``every_s`` seconds (and at the end).  Wall-clock time here
is only for the display, never for the simulation."""

from __future__ import annotations

import sys
import time


def _hms(s: float) -> str:
    s = int(round(s))
    h, r = divmod(s, 3600)
    m, s = divmod(r, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    def __init__(self, total: int, done: int = 0, failed: int = 0, stream=None, enabled: bool = True,
                 every_s: float = 10.0, width: int = 24, show: bool = True):
        self.total, self.done, self.failed = total, done, failed
        self.start_done = done
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s, self.width = every_s, width
        self._last = -1e9
        self.t0 = time.monotonic()
        self.started = False
        if show:
            self.start()

    def start(self) -> None:
        """Start the clock (rate and time left count from here) and draw the bar."""
        self.t0 = time.monotonic()
        self.started = True
        self.show(force=True)

    def line(self) -> str:
        el = time.monotonic() - self.t0
        new = self.done - self.start_done
        rate = new / el if el > 0 and new else 0.0
        left = self.total - self.done
        eta = _hms(left / rate) if rate > 0 else "?"
        k = int(self.width * self.done / self.total) if self.total else self.width
        bar = "#" * k + "." * (self.width - k)
        return (f"campaign [{bar}] {self.done}/{self.total} runs, {self.failed} failed, "
                f"{rate * 60:.1f} runs/min, elapsed {_hms(el)}, left {eta}")

    def show(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K")
            self.stream.flush()
        elif force or now - self._last >= self.every_s:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self._last = now

    def update(self, failed: bool) -> None:
        if not self.started:
            self.start()
        self.done += 1
        self.failed += int(failed)
        self.show(force=self.done == self.total)

    def close(self) -> None:
        if self.enabled and self.tty and self.started:
            self.stream.write("\n")
            self.stream.flush()
