"""What every CAN channel is, whichever backend carries it: the `CanPort` interface and the
receiving half they share (`FrameQueue`). Kept apart from the backends so that each backend
(python-can buses in `can`, the asyncio socketcand client) builds on it without importing the
others."""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from typing import Protocol

import can

from idhil.bridges.errors import LinkDown, LinkTimeout

log = logging.getLogger(__name__)


class CanPort(Protocol):
    """What every CAN channel offers, whichever backend carries it."""

    url: str
    dropped: int
    received: int
    sent: int

    async def send(self, msg: can.Message) -> None: ...
    async def recv(self, timeout: float) -> can.Message: ...
    def pending(self) -> int: ...
    def discard_pending(self) -> int: ...
    async def close(self) -> None: ...



class FrameQueue:
    """The receiving half every CAN port shares: a bounded queue of frames that drops the
    oldest (and counts) when full, a waiter with a timeout, and a failure flag."""

    def __init__(self, url: str, queue_size: int = 1024) -> None:
        self.url = url
        self._queue: deque[can.Message] = deque()
        self._queue_size = queue_size
        self._waiter: asyncio.Future[None] | None = None
        self._error: BaseException | None = None
        self._closed = False
        self.dropped = 0
        self.received = 0
        self.sent = 0

    def _deliver(self, msg: can.Message) -> None:
        if len(self._queue) >= self._queue_size:
            self._queue.popleft()
            self.dropped += 1
            if self.dropped == 1:  # said once: a reader that fell behind drops many
                log.warning("%s: receive queue full (%d frames): dropping the oldest, counted "
                            "in `dropped`", self.url, self._queue_size)
        self._queue.append(msg)
        self.received += 1
        self._wake()

    def _fail(self, exc: BaseException) -> None:
        self._error = exc
        self._wake()

    def _wake(self) -> None:
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    def _check_up(self) -> None:
        if self._error is not None or self._closed:
            raise LinkDown(self.url, f"bus is down: {self._error or 'closed'}")

    async def recv(self, timeout: float) -> can.Message:
        """The next frame; LinkTimeout after `timeout` s, LinkDown if the bus failed."""
        if self._queue:
            return self._queue.popleft()
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while not self._queue:
            self._check_up()
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise LinkTimeout(self.url, f"no frame within {timeout * 1e3:.1f} ms")
            self._waiter = loop.create_future()
            try:
                async with asyncio.timeout(remaining):
                    await self._waiter
            except TimeoutError:
                pass
            finally:
                self._waiter = None
        return self._queue.popleft()

    def pending(self) -> int:
        return len(self._queue)

    def discard_pending(self) -> int:
        n = len(self._queue)
        self._queue.clear()
        return n

    async def close(self) -> None:
        self._closed = True
        self._wake()

    async def __aenter__(self) -> FrameQueue:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
