"""The host side of an AK link: one request at a time, at most `max_rate_hz`, each with a
timeout, over any byte stream URL (TCP or serial), reconnecting with backoff after a drop.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass, field

from idhil.bridges.backoff import Backoff, Reconnector
from idhil.bridges.codecs import ak_telegram as ak
from idhil.bridges.devices.rate_limit import MinInterval
from idhil.bridges.errors import DeviceRefused, FrameError, LinkDown, LinkTimeout
from idhil.bridges.transports.byte_stream import ByteStream
from idhil.bridges.transports.stream import connect_stream

log = logging.getLogger(__name__)


class AkRefused(DeviceRefused):
    """The device answered a refusal word (BS, SE, DF, OF, NA) or ???? to `code`."""

    def __init__(self, where: str, code: str, status: ak.AkStatus | None) -> None:
        what = status.meaning if status is not None else "unknown function code (????)"
        super().__init__(where, f"{code} refused: {what}")
        self.code = code
        self.status = status


@dataclass(frozen=True, slots=True)
class AkLinkConfig:
    url: str
    channel: int = 0
    max_rate_hz: float = 10.0  # AK is a slow supervisory link
    timeout_s: float = 0.3  # per telegram, from write to the reply's ETX
    busy_retry_s: float = 1.0  # how long BS replies are retried before giving up
    connect_timeout_s: float = 2.0
    backoff: Backoff = field(default_factory=Backoff)
    dont_care: int = ak.DEFAULT_DONT_CARE


@dataclass(slots=True)
class AkLinkStats:
    requests: int = 0
    replies: int = 0
    timeouts: int = 0
    stale_replies: int = 0  # replies to another code (late answers), skipped
    bad_frames: int = 0
    busy_retries: int = 0
    status_changes: int = 0


class AkClient:
    def __init__(self, config: AkLinkConfig) -> None:
        self.config = config
        self.url = config.url
        self.stats = AkLinkStats()
        self.error_status = 0
        self._splitter = ak.AkSplitter()
        self._limit = MinInterval(1.0 / config.max_rate_hz)
        self._lock = asyncio.Lock()
        self._dirty = False  # a reply may still be on its way: flush before the next request
        self._link: Reconnector[ByteStream] = Reconnector(
            config.url, lambda: connect_stream(config.url, config.connect_timeout_s),
            config.backoff,
        )

    @property
    def opens(self) -> int:
        """How often the link was opened (1 + reconnects)."""
        return self._link.opens

    @property
    def dropped_bytes(self) -> int:
        return self._splitter.dropped_bytes

    async def connect(self) -> None:
        await self._link.get()

    async def close(self) -> None:
        await self._link.close()

    async def request(self, code: str, *data: str, timeout_s: float | None = None) -> ak.AkReply:
        """Send `code` with `data`, return the device's reply. Raises AkRefused (refusal
        words, ????), FrameError (garbled reply), LinkTimeout, LinkDown, ConnectError. BS is
        retried for `busy_retry_s`, within the rate limit."""
        deadline = time.monotonic() + self.config.busy_retry_s
        while True:
            try:
                return await self._once(code, data, timeout_s or self.config.timeout_s)
            except AkRefused as exc:
                if exc.status is not ak.AkStatus.BUSY or time.monotonic() >= deadline:
                    raise
                self.stats.busy_retries += 1
                log.debug("%s: %s answered busy; retrying", self.url, code)

    async def _once(self, code: str, data: tuple[str, ...], timeout_s: float) -> ak.AkReply:
        cmd = ak.AkCommand(code, self.config.channel, data, self.config.dont_care)
        frame = ak.encode_command(cmd, self.url)
        async with self._lock:
            await self._limit.wait()
            stream = await self._link.get()
            if self._dirty:
                await stream.discard_pending()
                self._splitter.reset()
                self._dirty = False
            self.stats.requests += 1
            try:
                await stream.write(frame)
                reply = await self._read_reply(stream, code, timeout_s)
            except LinkTimeout:
                self.stats.timeouts += 1
                self._dirty = True
                raise
            except FrameError:
                self.stats.bad_frames += 1
                self._dirty = True
                raise
            except LinkDown:
                await self._link.drop()
                raise
        self.stats.replies += 1
        if reply.error_status != self.error_status:
            self.stats.status_changes += 1
            self.error_status = reply.error_status
        if reply.unknown:
            raise AkRefused(self.url, code, None)
        if reply.refusal is not None:
            raise AkRefused(self.url, code, reply.refusal)
        return reply

    async def _read_reply(self, stream: ByteStream, code: str, timeout_s: float) -> ak.AkReply:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise LinkTimeout(self.url, f"no reply to {code} within {timeout_s * 1e3:.0f} ms")
            try:
                chunk = await stream.read_some(remaining)
            except LinkTimeout:
                raise LinkTimeout(
                    self.url, f"no reply to {code} within {timeout_s * 1e3:.0f} ms"
                ) from None
            for telegram in self._splitter.feed(chunk):
                reply = ak.decode_reply(telegram, self.url)
                if reply.code == code or reply.unknown:
                    return reply
                self.stats.stale_replies += 1
                log.warning("%s: dropped a %s reply while waiting for %s (an earlier request's "
                            "late answer)", self.url, reply.code, code)


def number(where: str, reply: ak.AkReply, index: int = 0) -> float:
    """Data word `index` of a reply as a float (FrameError if missing or not a number)."""
    try:
        value = float(reply.data[index])
    except (IndexError, ValueError):
        raise FrameError(where, f"{reply.code} reply has no number at word {index}: "
                         f"{' '.join(reply.data)!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise FrameError(where, f"{reply.code} reply word {index} is not finite")
    return value

