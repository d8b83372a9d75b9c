"""Device adapters: the I/O edge between a rig site's pure step and its device.

Each step the site's wanted set points go through the safety supervisor, and what it lets
through is sent in one exchange (dyno: CAN fast loop; cycler: SCPI or CAN), whose readback
the next step uses. An exchange still in flight when the next step comes is not doubled up:
that step sends nothing and reads nothing new (the heartbeat watchdog counts it). Any
device error latches the driver's fault; the supervisor trips and the runtime puts the
device in its safe state.

Between readying and the run's first step (the readiness barrier, while the other sites
ready theirs) the adapter holds the device at the supervisor's safe values, one exchange
every HOLD_PERIOD_S (`hold`): the device's own communication watchdog stays fed however long
the others take, and the first step finds a fresh readback.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from idhil.runtime.rig.safety import Supervisor

# An exchange at rest this often while waiting for the start: well inside the devices' own
# watchdogs (the dyno's CAN command timeout is 0.5 s, the cycler's watchdog 2 s by default).
HOLD_PERIOD_S = 0.1


@dataclass
class DeviceAdapter:
    name: str
    exchange: Callable[[tuple[float, ...]], Awaitable[tuple[float, ...]]]
    safe_state_fn: Callable[[], Awaitable[Any]]
    close_fn: Callable[[], Awaitable[None]]
    supervisor: Supervisor
    rest: tuple[float, ...]
    latest: tuple[float, ...] = ()
    fresh: bool = False
    error: str = ""
    pending: asyncio.Task | None = None
    sent_log: list[tuple[int, tuple[float, ...]]] = field(default_factory=list)
    late: int = 0

    def __post_init__(self) -> None:
        self.latest = self.rest

    def reading(self) -> tuple[tuple[float, ...], bool]:
        """(last readback, whether it is new since the last call)."""
        fresh, self.fresh = self.fresh, False
        return self.latest, fresh

    def send(self, k: int, command: tuple[float, ...]) -> None:
        if self.pending is not None and not self.pending.done():
            self.late += 1
            return
        self.sent_log.append((k, command))
        self.pending = asyncio.create_task(self._exchange(command))

    async def hold(self, done: asyncio.Event) -> None:
        """Send the safe values every HOLD_PERIOD_S until `done` is set; returns with no
        exchange in flight (the first step's own exchange must not find one)."""
        while not done.is_set():
            self.send(-1, self.supervisor.safe)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(done.wait(), HOLD_PERIOD_S)
        if self.pending is not None and not self.pending.done():
            with contextlib.suppress(BaseException):
                await self.pending

    async def _exchange(self, command: tuple[float, ...]) -> None:
        try:
            self.latest = await self.exchange(command)
            self.fresh = True
        except Exception as exc:  # a device error must reach the supervisor, not the loop
            self.error = f"{type(exc).__name__}: {exc}"

    async def safe_state(self) -> str:
        """Put the device in its safe state; returns the driver's report (never raises)."""
        if self.pending is not None and not self.pending.done():
            self.pending.cancel()
            with contextlib.suppress(BaseException):
                await self.pending
        try:
            return str(await asyncio.wait_for(self.safe_state_fn(), 5.0))
        except Exception as exc:
            return f"safe state failed: {type(exc).__name__}: {exc}"

    async def close(self) -> None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.close_fn(), 5.0)
