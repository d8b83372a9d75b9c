"""The host side of an SCPI line link: one line out, at most one line back, with a timeout;
reconnect with backoff after a drop.

SCPI replies carry no request id, so a reply that arrives after its timeout could be taken
for the answer to the next line. Two guards: after a timeout (or a garbled reply) the next
request first flushes the input and waits, up to `resync_max_s`, for the line to stay quiet
for `resync_quiet_s`; and a reply with another number of fields than the query asked for is
skipped as stale (counted) while the real answer is awaited.

An instrument answers nothing to a line it refuses (IEEE 488.2: the error goes to its
queue), so a refused query looks like a timeout. Supervisory queries (`explain=True`) then
ask SYST:ERR? why, and a refusal raises ScpiDeviceError with the instrument's own entry;
the 10 ms step path does not pay for that."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import TypeVar

from idhil.bridges.backoff import Backoff, Reconnector
from idhil.bridges.codecs import scpi_errors as se
from idhil.bridges.codecs.scpi_line import parse_response
from idhil.bridges.errors import BridgeError, FrameError, LinkDown, LinkTimeout
from idhil.bridges.transports.byte_stream import ByteStream
from idhil.bridges.transports.stream import connect_stream

MAX_ERRORS_DRAINED = 20
T = TypeVar("T")


class ScpiClient:
    def __init__(self, url: str, backoff: Backoff | None = None,
                 connect_timeout_s: float = 2.0, resync_quiet_s: float = 0.02,
                 resync_max_s: float = 0.2) -> None:
        self.url = url
        self.resync_quiet_s = resync_quiet_s
        self.resync_max_s = resync_max_s
        self.stale_replies = 0
        self._link: Reconnector[ByteStream] = Reconnector(
            url, lambda: connect_stream(url, connect_timeout_s), backoff or Backoff()
        )
        self._lock = asyncio.Lock()
        self._dirty = False
        self.flushed_bytes = 0
        self.timeouts = 0
        self.has_error_all: bool | None = None  # SYST:ERR:ALL? answered; None: not tried yet

    async def connect(self) -> None:
        await self._link.get()

    async def close(self) -> None:
        await self._link.close()

    async def send(self, line: str) -> None:
        """A line without queries (no reply expected)."""
        async with self._lock:
            stream = await self._prepare()
            await self._guard(stream.write((line + "\n").encode("ascii")))

    async def query(self, line: str, fields: int, timeout_s: float,
                    explain: bool = False) -> list[str]:
        """Send `line`, return the `fields` fields of its reply (FrameError if the reply is
        not ASCII or malformed, LinkTimeout, LinkDown; with `explain`, ScpiDeviceError when
        the instrument says it refused the line)."""
        try:
            return await self._query(line, fields, timeout_s)
        except LinkTimeout:
            if not explain:
                raise
            entry = await self._why_unanswered(timeout_s)
            if entry is None:
                raise
            raise se.ScpiDeviceError(self.url, entry, line) from None

    async def _why_unanswered(self, timeout_s: float) -> se.ScpiErrorEntry | None:
        """The newest error the instrument queued (the queue is drained: older entries
        belong to earlier lines), or None (no error, or no answer)."""
        try:
            entries = await self.errors(timeout_s)
        except BridgeError:
            return None
        return entries[-1] if entries else None

    async def _query(self, line: str, fields: int, timeout_s: float) -> list[str]:
        async with self._lock:
            stream = await self._prepare()
            loop = asyncio.get_running_loop()
            deadline = loop.time() + timeout_s
            await self._guard(stream.write((line + "\n").encode("ascii")))
            misshapen: FrameError | None = None
            while True:
                remaining = max(0.0, deadline - loop.time())
                try:
                    reply = await self._guard(stream.read_until(b"\n", remaining))
                except LinkTimeout:
                    if misshapen is not None:  # a wrong-shaped reply and nothing better
                        raise misshapen from None
                    # The query's own budget, not what the write left of it.
                    raise LinkTimeout(self.url, f"no b'\\n'-terminated reply within "
                                      f"{timeout_s * 1e3:.1f} ms to {line[:60]!r}") from None
                try:
                    return parse_response(self.url, reply, fields)
                except FrameError as exc:
                    self._dirty = True
                    if not exc.problem.startswith(f"expected {fields} response field"):
                        raise
                    self.stale_replies += 1  # an earlier line's late answer, or truncated
                    misshapen = exc

    async def errors(self, timeout_s: float) -> list[se.ScpiErrorEntry]:
        """Drain the instrument's error queue, oldest entry first: in one round trip with
        SYST:ERR:ALL? where the instrument has it, else SYST:ERR? until 0. An instrument
        without ALL? answers nothing and queues -113 for it, found on the first try: that
        entry is left out and SYST:ERR? is used from then on."""
        if self.has_error_all is not False:
            try:
                (text,) = await self._query(":SYST:ERR:ALL?", 1, timeout_s)
            except LinkTimeout:
                if self.has_error_all:  # it answered before: this is a real timeout
                    raise
                self.has_error_all = False
                drained = await self._drain_errors(timeout_s)
                if drained and drained[-1].code == se.UNDEFINED_HEADER:
                    drained.pop()  # the -113 our ALL? caused
                return drained
            self.has_error_all = True
            return [e for e in se.parse_error_list(self.url, text) if e.code != se.NO_ERROR]
        return await self._drain_errors(timeout_s)

    async def _drain_errors(self, timeout_s: float) -> list[se.ScpiErrorEntry]:
        out: list[se.ScpiErrorEntry] = []
        for _ in range(MAX_ERRORS_DRAINED):
            (text,) = await self._query(":SYST:ERR?", 1, timeout_s)
            entry = se.parse_error_entry(self.url, text)
            if entry.code == se.NO_ERROR:
                break
            out.append(entry)
        return out

    async def _prepare(self) -> ByteStream:
        stream = await self._link.get()
        if self._dirty:
            self._dirty = False
            self.flushed_bytes += await stream.discard_pending()
            loop = asyncio.get_running_loop()
            until = loop.time() + self.resync_max_s
            while loop.time() < until:  # a late reply may still be on its way
                try:
                    self.flushed_bytes += len(await stream.read_some(self.resync_quiet_s))
                except LinkTimeout:
                    break
        return stream

    async def _guard(self, aw: Awaitable[T]) -> T:
        """Await one read or write: a timeout leaves the line dirty (flushed before the
        next request); a dropped link is closed so the next request reconnects."""
        try:
            return await aw
        except LinkTimeout:
            self.timeouts += 1
            self._dirty = True
            raise
        except FrameError:
            self._dirty = True
            raise
        except LinkDown:
            await self._link.drop()
            raise
