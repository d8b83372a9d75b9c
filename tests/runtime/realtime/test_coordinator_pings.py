"""The coordinator's clock pings: each ping of a series takes its own site's answer to it,
never a late answer to an earlier ping (after one answer slower than the wait, every later
ping would read its predecessor's and the site would end the series with no sample)."""

from __future__ import annotations

import asyncio

from idhil.runtime.realtime import messages
from idhil.runtime.realtime.coordinator import answer_to


def pong(i: int) -> messages.Pong:
    return messages.Pong(i, 10 * i, 10 * i + 1, 10 * i + 2)


def test_late_answers_to_earlier_pings_and_other_sites_answers_are_passed_over():
    async def scenario():
        q: asyncio.Queue = asyncio.Queue()
        for item in (("battery", pong(1), 100), ("engine", pong(2), 101),
                     ("battery", pong(2), 102), ("battery", pong(3), 103)):
            q.put_nowait(item)
        got = await answer_to(q, "battery", 2, 1.0)
        return got, q.qsize()

    got, left = asyncio.run(scenario())
    assert got == (pong(2), 102)
    assert left == 1  # the answer to the next ping stays for it


def test_a_site_that_answers_only_an_earlier_ping_gives_no_sample():
    async def scenario():
        q: asyncio.Queue = asyncio.Queue()
        q.put_nowait(("battery", pong(1), 100))
        return await answer_to(q, "battery", 2, 0.05)

    assert asyncio.run(scenario()) is None


def test_an_answer_that_comes_while_waiting_is_taken():
    async def scenario():
        q: asyncio.Queue = asyncio.Queue()

        async def answer():
            await asyncio.sleep(0.02)
            q.put_nowait(("vehicle", pong(1), 99))  # late, to the ping before
            q.put_nowait(("vehicle", pong(2), 100))

        task = asyncio.create_task(answer())
        got = await answer_to(q, "vehicle", 2, 5.0)
        await task
        return got

    assert asyncio.run(scenario()) == (pong(2), 100)
