"""CAN channels opened by URL, on python-can buses, with an async send/recv surface.

    can://virtual/ch0                          python-can virtual bus (one process)
    can://socketcand/127.0.0.1:29536/can0      a bus served by socketcand, over TCP
    can://socketcan/can0                       a kernel SocketCAN interface (on rigs)
    can://<interface>/<channel>?bitrate=500000 any other python-can interface by name

Query parameters are python-can's usual configuration keys (bitrate, fd, data_bitrate,
receive_own_messages, tcp_tune, ...), passed to `can.Bus`. `udp_multicast` is refused: its
traffic leaves loopback.

Reception runs on a python-can Notifier (its reader thread hands each frame to the event
loop), into a bounded queue; when the queue is full the oldest frame is dropped and counted.

socketcand is the exception: `can://socketcand/...` is served by the asyncio client in
`bridges.transports.socketcand_client`, because python-can 4.6's socketcand bus spins at full
CPU on a connection its server closed, and reads its greeting without a timeout.
`?client=python-can` selects python-can's own socketcand bus instead.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import AsyncIterator
from typing import Any

import can

from idhil.bridges.errors import ConnectError, LinkDown, UrlError
from idhil.bridges.transports.can_port import CanPort, FrameQueue
from idhil.bridges.transports.socketcand_client import connect_socketcand
from idhil.bridges.url import LinkUrl, coerce_param, parse_url

DEFAULT_CONNECT_TIMEOUT_S = 3.0
REFUSED_INTERFACES = frozenset({"udp_multicast"})


def bus_config(url: str | LinkUrl) -> dict[str, Any]:
    """The keyword arguments of `can.Bus` for a `can://` URL."""
    u = parse_url(url) if isinstance(url, str) else url
    if u.scheme != "can":
        raise UrlError(u.text, "a CAN URL starts with can://")
    interface = u.netloc
    if not interface:
        raise UrlError(u.text, "missing interface (can://virtual/ch0, can://socketcan/can0, ...)")
    if interface in REFUSED_INTERFACES:
        raise UrlError(u.text, f"interface {interface!r} is not allowed (multicast leaves "
                       "loopback); use socketcand")
    if interface not in can.VALID_INTERFACES:
        raise UrlError(u.text, f"python-can has no interface {interface!r} (e.g. virtual, "
                       "socketcan, socketcand, pcan, kvaser, vector)")
    rest = u.path.lstrip("/")
    cfg: dict[str, Any] = {k: coerce_param(v) for k, v in u.params.items()}
    cfg["interface"] = interface
    if interface == "socketcand":
        hostport, sep, channel = rest.partition("/")
        if not sep or not channel:
            raise UrlError(u.text, "expected can://socketcand/<host>:<port>/<channel>")
        cfg["host"], cfg["port"] = u.host_port(hostport)
        cfg["channel"] = channel
        cfg.setdefault("tcp_tune", True)
    else:
        if not rest:
            raise UrlError(u.text, f"missing channel (can://{interface}/<channel>)")
        cfg["channel"] = rest
    return cfg


class _QueueListener(can.Listener):
    """Runs on the event loop (the Notifier hands frames over with call_soon_threadsafe)."""

    def __init__(self, channel: CanChannel) -> None:
        self._channel = channel

    def on_message_received(self, msg: can.Message) -> None:
        self._channel._deliver(msg)

    def on_error(self, exc: Exception) -> None:
        self._channel._fail(exc)


class CanChannel(FrameQueue):
    """One node on a python-can bus. `send` and `recv` never block the event loop for
    long; `recv` always has a timeout."""

    def __init__(self, url: str, bus: can.BusABC, queue_size: int = 1024) -> None:
        super().__init__(url, queue_size)
        self.bus = bus
        loop = asyncio.get_running_loop()
        # a short reader timeout keeps close() quick; the thread polls at 20 Hz when idle
        self._notifier = can.Notifier(bus, [_QueueListener(self)], timeout=0.05, loop=loop)

    async def send(self, msg: can.Message) -> None:
        """Put one frame on the bus; LinkDown if the bus has failed."""
        self._check_up()
        try:
            self.bus.send(msg, timeout=0.05)
        except (can.CanError, OSError) as exc:
            raise LinkDown(self.url, f"send failed: {exc}") from exc
        self.sent += 1

    async def close(self) -> None:
        if self._closed:
            return
        await super().close()
        notifier, bus = self._notifier, self.bus
        # joining the reader thread takes up to its poll interval; keep it off the loop
        await asyncio.get_running_loop().run_in_executor(None, _shutdown, notifier, bus)


def _shutdown(notifier: can.Notifier, bus: can.BusABC) -> None:
    notifier.stop(timeout=1.0)
    with contextlib.suppress(Exception):  # a bus whose link already died may fail to close
        bus.shutdown()


async def _probe_tcp(url: str, host: str, port: int, timeout: float) -> None:
    """python-can's socketcand client retries a refused connect in a busy loop for 10 s;
    a quick probe first turns a missing server into a prompt ConnectError."""
    try:
        async with asyncio.timeout(timeout):
            _, writer = await asyncio.open_connection(host, port)
    except (TimeoutError, OSError) as exc:
        raise ConnectError(url, f"socketcand server {host}:{port} not reachable: {exc}") from None
    writer.close()
    with contextlib.suppress(OSError):
        await writer.wait_closed()


async def _make_bus(url: str, cfg: dict[str, Any], timeout: float) -> can.BusABC:
    """Create the bus on a daemon thread: some interfaces block in their constructor
    (socketcand reads its greeting without a timeout), and a daemon thread cannot hold up
    the process at exit the way an executor thread would."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[can.BusABC] = loop.create_future()

    def settle(result: can.BusABC | None, exc: BaseException | None) -> None:
        if fut.done():
            if result is not None:  # too late: nobody will use it
                with contextlib.suppress(Exception):
                    result.shutdown()
            return
        if exc is not None:
            fut.set_exception(exc)
        else:
            fut.set_result(result)  # type: ignore[arg-type]

    def work() -> None:
        try:
            bus = can.Bus(**cfg)
        except BaseException as exc:  # handed to the awaiting coroutine
            loop.call_soon_threadsafe(settle, None, exc)
        else:
            loop.call_soon_threadsafe(settle, bus, None)

    threading.Thread(target=work, name=f"open {url}", daemon=True).start()
    try:
        async with asyncio.timeout(timeout):
            return await fut
    except TimeoutError:
        raise ConnectError(url, f"bus did not open within {timeout:.2f} s") from None
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        raise ConnectError(url, f"cannot open bus: {exc}") from exc


async def connect_can(url: str, timeout: float = DEFAULT_CONNECT_TIMEOUT_S) -> CanPort:
    """Open the CAN channel `url` names (ConnectError on failure, UrlError on a bad URL)."""
    cfg = bus_config(url)
    if cfg["interface"] == "socketcand":
        client = cfg.pop("client", "asyncio")
        if client == "asyncio":
            return await connect_socketcand(url, cfg["host"], cfg["port"], cfg["channel"],
                                            timeout)
        if client != "python-can":
            raise UrlError(url, f"client={client!r}: expected asyncio or python-can")
        await _probe_tcp(url, cfg["host"], cfg["port"], min(timeout, 1.0))
    bus = await _make_bus(url, cfg, timeout)
    return CanChannel(url, bus)


@contextlib.asynccontextmanager
async def open_can(
    url: str, timeout: float = DEFAULT_CONNECT_TIMEOUT_S
) -> AsyncIterator[CanPort]:
    """`async with open_can(url) as ch:` — the bus is shut down on exit."""
    ch = await connect_can(url, timeout)
    try:
        yield ch
    finally:
        await ch.close()
