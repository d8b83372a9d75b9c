"""TCP byte streams over real loopback sockets: round trip, Nagle off, every read bounded,
errors that name the URL, reconnect with backoff."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import time
from collections.abc import AsyncIterator

import pytest

from idhil.bridges.backoff import Backoff, Reconnector, connect_with_backoff
from idhil.bridges.errors import ConnectError, FrameError, LinkDown, LinkTimeout
from idhil.bridges.transports.stream import connect_stream, open_stream


@contextlib.asynccontextmanager
async def echo_server() -> AsyncIterator[str]:
    """A TCP echo server (b"bye\\n" hangs up); yields its URL, and on exit waits for its
    handlers so no writer outlives the event loop."""
    handlers: set[asyncio.Task[None]] = set()

    async def echo(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        handlers.add(asyncio.current_task())  # type: ignore[arg-type]
        with contextlib.suppress(ConnectionError):
            while data := await r.read(4096):
                if data == b"bye\n":
                    break
                w.write(data)
        w.close()

    srv = await asyncio.start_server(echo, "127.0.0.1", 0)
    try:
        yield f"tcp://127.0.0.1:{srv.sockets[0].getsockname()[1]}"
    finally:
        srv.close()
        if handlers:
            await asyncio.wait(handlers, timeout=1.0)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_round_trip_and_nodelay(run):
    async def main():
        async with echo_server() as url, open_stream(url) as s:
            await s.write(b"*IDN?\n")
            assert await s.read_until(b"\n", timeout=1.0) == b"*IDN?\n"
            sock = s.get_extra_info("socket")
            assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
            assert (s.bytes_in, s.bytes_out) == (6, 6)

    run(main())


def test_a_read_with_no_reply_times_out_naming_the_url_and_keeps_partial_data(run):
    async def main():
        async with echo_server() as url, open_stream(url) as s:
            await s.write(b"part")
            t0 = time.monotonic()
            with pytest.raises(LinkTimeout, match=url):
                await s.read_until(b"\n", timeout=0.05)
            assert time.monotonic() - t0 < 1.0
            await s.write(b"ial\n")
            assert await s.read_until(b"\n", timeout=1.0) == b"partial\n"
            await s.write(b"stale")
            await asyncio.sleep(0.05)
            assert await s.discard_pending() == 5
            with pytest.raises(LinkTimeout):
                await s.read_some(timeout=0.02)

    run(main())


def test_peer_hang_up_is_link_down(run):
    async def main():
        async with echo_server() as url, open_stream(url) as s:
            await s.write(b"bye\n")
            with pytest.raises(LinkDown, match="closed"):
                await s.read_until(b"\n", timeout=1.0)

    run(main())


def test_an_overlong_line_is_a_frame_error_not_a_hang(run):
    async def main():
        async with echo_server() as url, open_stream(url) as s:
            await s.write(b"x" * 70000)
            await asyncio.sleep(0.05)
            with pytest.raises(FrameError, match="within"):
                await s.read_until(b"\n", timeout=1.0)

    run(main())


def test_connect_refused_names_the_url(run):
    url = f"tcp://127.0.0.1:{free_port()}"
    with pytest.raises(ConnectError, match=url):
        run(connect_stream(url, timeout=0.5))


def test_backoff_delays_grow_and_are_capped():
    assert list(Backoff(0.1, 2.0, 0.5, 5).delays()) == [0.1, 0.2, 0.4, 0.5]


def test_connect_with_backoff_gives_up_after_its_attempts_each_retry_logged(run, caplog):
    url = f"tcp://127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    caplog.set_level(logging.DEBUG, logger="idhil.bridges.backoff")
    with pytest.raises(ConnectError, match="gave up after 3 attempts"):
        run(connect_with_backoff(url, lambda: connect_stream(url, 0.2), Backoff(0.01, 2, 1, 3)))
    assert time.monotonic() - t0 < 2.0
    retries = [r for r in caplog.records if r.name == "idhil.bridges.backoff"]
    assert [r.levelno for r in retries] == [logging.DEBUG] * 2  # before attempts 2 and 3
    assert url in retries[0].getMessage() and "retrying in" in retries[0].getMessage()


def test_reconnector_reopens_a_dropped_link_once_the_server_is_back(run):
    async def main():
        port = free_port()
        url = f"tcp://127.0.0.1:{port}"
        link = Reconnector(url, lambda: connect_stream(url, 0.2), Backoff(0.02, 2.0, 0.2, 10))

        async def late_server():
            await asyncio.sleep(0.1)
            return await asyncio.start_server(lambda r, w: w.close(), "127.0.0.1", port)

        server_task = asyncio.create_task(late_server())
        s = await link.get()  # retries with backoff until the server listens
        assert link.opens == 1 and not s.at_eof
        await link.drop()
        assert link.link is None
        await link.get()
        assert link.opens == 2
        await link.close()
        (await server_task).close()

    run(main())
