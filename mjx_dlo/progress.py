"""A one-line progress bar on stderr: done/total, rate and ETA (`quiet` turns it off)."""

from __future__ import annotations

import sys
import time


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Counts units of work (episodes, epochs) towards a total.

    The rate counts only the work done by this process, so that a resumed job does not
    report the previous run's episodes as instantaneous.
    """

    def __init__(self, total: int, unit: str, label: str = "", done: int = 0, quiet: bool = False, stream=None):
        self.total, self.unit, self.label, self.quiet = total, unit, label, quiet
        self.stream = stream if stream is not None else sys.stderr
        self.start_done, self.done = done, done
        self.t0 = time.perf_counter()
        self._line_open = False

    @property
    def rate(self) -> float:
        elapsed = time.perf_counter() - self.t0
        return (self.done - self.start_done) / elapsed if elapsed > 0 else 0.0

    def update(self, done: int, extra: str = "") -> None:
        self.done = done
        if self.quiet:
            return
        width = 24
        filled = int(width * min(done, self.total) / max(self.total, 1))
        rate = self.rate
        eta = _clock((self.total - done) / rate) if rate > 0 and done < self.total else "-"
        line = (f"\r{self.label}[{'#' * filled}{'.' * (width - filled)}] {done}/{self.total} {self.unit} "
                f"{rate:.1f} {self.unit}/s ETA {eta} {extra}")
        self.stream.write(line.ljust(96))
        self.stream.flush()
        self._line_open = True

    def close(self) -> None:
        if self._line_open and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()
        self._line_open = False
