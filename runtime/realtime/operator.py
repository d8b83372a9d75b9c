"""The operator at the coordinator's terminal: a prompt before each run, `a` to abort one,
`q` to stop the campaign, `clear` to clear a latched emergency stop.

A daemon thread reads stdin so that a terminal nobody types into never holds the process at
exit; an `a` is taken by the run under way, every other line waits for the next prompt, and
end of input counts as `q` for every prompt after it. With auto=True runs go back to back and
stdin is left alone (a latched e-stop is then cleared only by `idhil estop --clear`, or from
the console); a `q` given (from the console) still stops the campaign at the next run.

The console (realtime.console) hands its actions in through `submit`, so the page and the
terminal go through the same prompts and rules in one campaign. Each line carries who gave
it; what a line did (start, abort, stop, clear) is appended to `log_path` (operator.jsonl in
the campaign folder) with who gave it, as the console's e-stops and refused requests are.
"""

from __future__ import annotations

import asyncio
import json
import logging
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Line:
    """One line the operator gave: its text (stripped, lower case) and who gave it."""

    text: str
    by: str


def terminal_principal() -> str:
    return f"operator@{socket.gethostname()} (terminal)"


class Operator:
    def __init__(self, auto: bool, log_path: Path | None = None) -> None:
        self.auto = auto
        self.pending: list[Line] = []
        self.arrived = asyncio.Event()
        self.closed = False
        self.waiting: str | None = None  # the prompt waiting for a line: "start" or "clear"
        self.who = terminal_principal()  # who gave the line the last prompt took
        self.on_line: Callable[[], None] | None = None  # told of every line (the coordinator)
        self.log_path = log_path
        # End of input stops the campaign, unless the console serves it: a coordinator run
        # without a terminal (a service, stdin /dev/null) is then driven from the page.
        self.eof_stops = True

    def start(self) -> None:
        if self.auto:
            return
        loop = asyncio.get_running_loop()
        threading.Thread(target=self._read, args=(loop,), daemon=True,
                         name="operator-stdin").start()

    def _read(self, loop: asyncio.AbstractEventLoop) -> None:
        for line in sys.stdin:
            loop.call_soon_threadsafe(self.submit, line.strip().lower(), terminal_principal())
        loop.call_soon_threadsafe(self._close)

    def submit(self, text: str, by: str) -> None:
        """A line as if typed at the terminal, given by `by` (the console's way in)."""
        self.pending.append(Line(text, by))
        self.arrived.set()
        if self.on_line is not None:
            self.on_line()

    def _close(self) -> None:
        self.closed = True
        self.arrived.set()

    def say(self, text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    def record(self, action: str, by: str, **detail: Any) -> None:
        """Append one event to the campaign's operator log (never raises: the log must not
        stop a campaign; a failure to write it is logged)."""
        if self.log_path is None:
            return
        event = {"t_ns": time.time_ns(), "action": action, "by": by, **detail}
        try:
            with self.log_path.open("a", encoding="utf-8") as f:
                f.write(json.dumps(event) + "\n")
        except OSError as exc:
            log.error("operator event not recorded in %s: %s", self.log_path, exc)

    def _stop_pending(self) -> Line | None:
        return next((line for line in self.pending if line.text == "q"), None)

    async def answer(self, prompt: str, accept: Callable[[str], bool],
                     waiting: str = "start") -> str | None:
        """The first waiting or next typed line that `accept` takes; None at `q` or end of
        input. Lines it does not take are dropped. In auto mode: "" at once (None if a `q`
        is waiting). `waiting` names the prompt for the console while it waits."""
        if self.auto:
            stop = self._stop_pending()
            if stop is not None:
                self.pending.remove(stop)
                self.who = stop.by
                self.record("stop", stop.by)
                return None
            return ""
        self.say(prompt)
        self.waiting = waiting
        try:
            while True:
                while self.pending:
                    line = self.pending.pop(0)
                    if line.text == "q":
                        self.who = line.by
                        self.record("stop", line.by)
                        return None
                    if accept(line.text):
                        self.who = line.by
                        return line.text
                if self.closed and self.eof_stops:
                    return None
                self.arrived.clear()
                await self.arrived.wait()
        finally:
            self.waiting = None

    async def confirm(self, m: int, total: int) -> bool:
        """Enter (or any line but an abort or a clear) starts run m."""
        line = await self.answer(
            f"iteration {m} of {total - 1} is ready: Enter to start, q to stop the campaign",
            lambda s: not s.startswith(("a", "clear")))
        if line is not None and not self.auto:
            self.record("start", self.who, iteration=m)
        return line is not None

    async def clear_estop(self, detail: str) -> bool:
        """Ask the operator to clear a latched e-stop; False if they stop instead."""
        line = await self.answer(
            f"emergency stop latched ({detail}): make the rigs ready, then type clear + Enter "
            "to clear it (q stops the campaign)", lambda s: s == "clear", waiting="clear")
        if line is not None:
            self.record("clear", self.who, cause=detail)
        return line is not None

    def abort_requested(self) -> Line | None:
        """The first abort line waiting (all of them are taken), or None."""
        aborts = [line for line in self.pending if line.text.startswith("a")]
        self.pending = [line for line in self.pending if not line.text.startswith("a")]
        return aborts[0] if aborts else None
