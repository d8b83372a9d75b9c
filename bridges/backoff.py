"""Exponential backoff between reconnect attempts, and a holder that reopens a dropped link.

The one retry policy of idhil: device links, the sites' and the coordinator's broker
sessions and the publishing of records all wait by a `Backoff`.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import time
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

from idhil.bridges.errors import BridgeError, ConnectError

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Backoff:
    """Delays (s) initial, initial*factor, ... capped at `max_s`; at most `attempts` tries."""

    initial_s: float = 0.05
    factor: float = 2.0
    max_s: float = 2.0
    attempts: int = 6

    def delays(self) -> Iterator[float]:
        """The wait before each retry (one fewer than the attempts)."""
        return itertools.islice(self.forever(), self.attempts - 1)

    def forever(self) -> Iterator[float]:
        """The waits of a loop that never gives up (a site waiting for its broker): start a
        new iterator after each success."""
        d = self.initial_s
        while True:
            yield min(d, self.max_s)
            d *= self.factor


class Closeable(Protocol):
    async def close(self) -> None: ...


T = TypeVar("T", bound=Closeable)


async def connect_with_backoff(
    where: str, opener: Callable[[], Awaitable[T]], backoff: Backoff
) -> T:
    """Call `opener` until it succeeds; ConnectError naming `where` after the last attempt."""
    delays = backoff.delays()
    last: Exception | None = None
    t0 = time.monotonic()
    for attempt in range(1, backoff.attempts + 1):
        try:
            return await opener()
        except (BridgeError, OSError) as exc:
            last = exc
        if attempt < backoff.attempts:
            wait = next(delays)
            log.debug("%s: attempt %d of %d failed (%s); retrying in %.2f s", where, attempt,
                      backoff.attempts, last, wait)
            await asyncio.sleep(wait)
    raise ConnectError(
        where,
        f"gave up after {backoff.attempts} attempts in {time.monotonic() - t0:.2f} s: {last}",
    )


class Reconnector(Generic[T]):
    """Holds one open link; `get()` opens it (with backoff) when there is none, `drop()`
    closes a link that failed so the next `get()` reopens it."""

    def __init__(self, where: str, opener: Callable[[], Awaitable[T]], backoff: Backoff) -> None:
        self.where = where
        self._opener = opener
        self._backoff = backoff
        self._link: T | None = None
        self._lock = asyncio.Lock()
        self.opens = 0

    @property
    def link(self) -> T | None:
        return self._link

    async def get(self) -> T:
        if self._link is not None:
            return self._link
        async with self._lock:
            if self._link is None:
                self._link = await connect_with_backoff(self.where, self._opener, self._backoff)
                self.opens += 1
            return self._link

    async def drop(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            log.debug("%s: link dropped; the next use reopens it", self.where)
            # the link is already broken; closing it is best effort
            with contextlib.suppress(BridgeError, OSError):
                await link.close()

    async def close(self) -> None:
        await self.drop()
