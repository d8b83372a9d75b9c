"""The sweep's progress on stderr: one live line on a terminal, plain lines on a pipe."""

from __future__ import annotations

import sys
import time
from typing import TextIO

PLAIN_EVERY_S = 30.0  # [s] on a pipe, a progress line at most this often between cases


class SweepProgress:
    """Campaigns done, running and failed, and the time left at the pace so far."""

    def __init__(self, total: int, skipped: int = 0, stream: TextIO | None = None) -> None:
        self.out = stream or sys.stderr
        self.tty = self.out.isatty()
        self.total = total
        self.skipped = skipped  # complete before this run (a resumed sweep)
        self.ok = skipped
        self.failed = 0
        self.running = 0
        self.t0 = time.monotonic()
        self._last_plain = self.t0

    def say(self, line: str) -> None:
        """A line of its own (above the live line on a terminal)."""
        if self.tty:
            self.out.write("\r\033[K")
        self.out.write(line + "\n")
        self._live()

    def case_done(self, label: str, ok: bool, error: str, wall_s: float, worker: str) -> None:
        """A case finished: counted, and said in a line."""
        if ok:
            self.ok += 1
        else:
            self.failed += 1
        where = f" on {worker}" if worker else ""
        what = f"ok in {wall_s:.1f} s{where}" if ok else f"FAILED: {error}"
        self.say(f"[{self.ok + self.failed}/{self.total}] {label}: {what}")

    def tick(self, running: int) -> None:
        """Between cases: the live line (a terminal) or now and then a plain one (a pipe)."""
        self.running = running
        if self.tty:
            self._live()
        elif time.monotonic() - self._last_plain >= PLAIN_EVERY_S:
            self._last_plain = time.monotonic()
            self.out.write(self.status() + "\n")
            self.out.flush()

    def status(self) -> str:
        """done/running/failed of the total, and the ETA."""
        return (f"sweep: {self.ok} done, {self.running} running, {self.failed} failed of "
                f"{self.total}{self.eta()}")

    def eta(self) -> str:
        ran = self.ok + self.failed - self.skipped
        left = self.total - self.ok - self.failed
        if ran <= 0 or left <= 0:
            return ""
        per_case = (time.monotonic() - self.t0) / ran
        return f", about {_duration(per_case * left)} left"

    def _live(self) -> None:
        if self.tty:
            self.out.write("\r\033[K" + self.status())
        self.out.flush()

    def close(self) -> None:
        if self.tty:
            self.out.write("\r\033[K")
            self.out.flush()


def _duration(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"
