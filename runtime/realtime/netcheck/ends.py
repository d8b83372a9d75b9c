"""The two ends of a netcheck, over any data plane (links.data_plane: MQTT or UDP).

The probing end (the link's sender) leads; the measuring end (its receiver) answers:

1. find the peer: a ping every 0.25 s until a pong comes back (the two machines are started
   by hand, in either order), at most `wait_s`;
2. clock offset before: `pings` round trips, one after the other (offset.OffsetBracket);
3. probes: one sample per step on a fixed-step wall clock (clocks.wall_clock, the sites'
   clock; late steps run late rather than not at all, so a missed tick is never mistaken for
   a lost sample), each released through the emulated network (links.netem, the campaigns'
   own) when one is given, its emulated delay after the instant it was stamped and sent (a
   campaign counts from the step's deadline instead, for its arrival steps; here a late step
   would then meet a shorter path); then it waits for the network to release the last one;
4. clock offset after, as before;
5. end: the sender sends the end message (how many sent, when, both offsets) until the
   receiver acknowledges it with what it measured; the receiver then keeps acknowledging a
   repeated end (its ack was lost) until none has come for `linger_s`.

A message that is malformed or not netcheck's is dropped and counted, never raised. Each probe
run has its own session (wire): the measuring end follows the newest it has heard of and drops
the messages of those before (a probing end stopped and started again begins a fresh run),
the probing end drops replies to any run but its own. Either end gives up, with a
NetcheckError naming the other end, when it hears nothing for `wait_s`.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from idhil.bridges.errors import UserError
from idhil.runtime.clocks import clock_sync
from idhil.runtime.clocks.wall_clock import ClockConfig, FixedStepClock
from idhil.runtime.links.data_plane import DataPlane
from idhil.runtime.links.envelope import DropCounter, Envelope, EnvelopeError
from idhil.runtime.links.netem import RELEASE_ALLOWANCE_NS, Netem
from idhil.runtime.links.receiver import ACCEPTED, REORDERED, AcceptRules, Receiver
from idhil.runtime.links.scheduler import LoopScheduler
from idhil.runtime.realtime.netcheck.offset import OffsetBracket
from idhil.runtime.realtime.netcheck.trace import Measurement, measure
from idhil.runtime.realtime.netcheck.wire import Ack, End, Message, Ping, Pong, Wire

FIND_EVERY_S = 0.25  # a ping this often while looking for the peer
PING_TIMEOUT_S = 0.5  # a pong later than this is not waited for (its exchange is dropped)
PING_GAP_S = 0.005  # between the round trips of one offset series
END_EVERY_S = 0.3  # the end message again, until acknowledged
LINGER_S = 1.0  # the receiver re-acknowledges a repeated end for this long
START_MARGIN_S = 0.1  # from the offset series to step 0

Say = Callable[[str], None]


class NetcheckError(UserError, RuntimeError):
    """The other end cannot be reached, or stopped answering; the message names it."""


def _quiet(_: str) -> None:
    return None


@dataclass(frozen=True)
class ProbePlan:
    """What the probing end sends: `steps` samples every `dt_s` on `link` (pings and the end
    too), answers expected on `back`; per step the emulated delay (ms) and loss, or None for
    the path as it is."""

    link: str
    back: str
    peer: str  # the other end's site, for messages
    steps: int
    dt_s: float
    delay_ms: np.ndarray | None = None
    lost: np.ndarray | None = None
    wait_s: float = 60.0
    pings: int = 32
    clock_bound_ns: int = 0  # > 0: `--clock system`, offset taken as 0 within this bound


@dataclass(frozen=True)
class ProbeResult:
    end: End
    ack: Ack
    release: dict[str, float]  # how late the emulated network released its samples (ms)
    clock: dict[str, Any]  # the probe clock's lateness statistics (clocks.wall_clock)


class _End:
    """What both ends share: the plane, the wire, and the tally of what they dropped."""

    def __init__(self, plane: DataPlane, wire: Wire, say: Say) -> None:
        self.plane = plane
        self.wire = wire
        self.say = say
        self.drops = DropCounter()

    def deliver(self, payload: bytes, arrival_ns: int) -> None:
        """What the data plane hands over: decoded, or dropped and counted."""
        try:
            session, msg = self.wire.read(payload)
        except EnvelopeError as exc:
            self.drops.drop(exc.reason)
            return
        self.take(session, msg, arrival_ns)

    def take(self, session: int, msg: Message, arrival_ns: int) -> None:
        raise NotImplementedError


class ProbeEnd(_End):
    """The link's sender: finds the receiver, brackets the probe run with offset series."""

    def __init__(self, plane: DataPlane, wire: Wire, plan: ProbePlan, say: Say = _quiet) -> None:
        super().__init__(plane, wire, say)
        self.plan = plan
        self._pongs: asyncio.Queue[tuple[Pong, int]] = asyncio.Queue()
        self._acks: asyncio.Queue[Ack] = asyncio.Queue()
        self._ids = itertools.count()

    def take(self, session: int, msg: Message, arrival_ns: int) -> None:
        if session != self.wire.session:
            self.drops.drop("session")
        elif isinstance(msg, Pong):
            self._pongs.put_nowait((msg, arrival_ns))
        elif isinstance(msg, Ack):
            self._acks.put_nowait(msg)
        else:
            self.drops.drop("kind")

    async def run(self) -> ProbeResult:
        p = self.plan
        self.plane.attach(self.deliver)
        try:
            self.say(f"waiting for the {p.peer} end (at most {p.wait_s:g} s)")
            await self._find_peer()
            before = await self._series()
            self.say(f"probing {p.steps} samples at {p.dt_s * 1e3:g} ms "
                     f"({p.steps * p.dt_s:g} s)")
            start_ns, netem, clock = await self._probe()
            after = await self._series()
            rtt_p50 = int(np.median([s.rtt_ns for s in before + after]))
            offset = OffsetBracket(clock_sync.estimate(before), clock_sync.estimate(after),
                                   rtt_p50, p.clock_bound_ns)
            end = End(p.steps, round(p.dt_s * 1e9), start_ns, offset, netem.dropped)
            ack = await self._close(end)
        finally:
            self.plane.detach()
        return ProbeResult(end, ack, netem.release_stats(), clock)

    async def _exchange(self, timeout_s: float) -> clock_sync.OffsetSample | None:
        """One ping/pong round trip; None if its pong does not come within timeout_s."""
        i = next(self._ids)
        t1 = time.time_ns()
        self.plane.send(self.plan.link, self.wire.ping(Ping(i, t1)))
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                while True:
                    pong, t4 = await self._pongs.get()
                    if pong.id == i and pong.t1 == t1:
                        return clock_sync.OffsetSample(t1, pong.t2, pong.t3, t4)
        return None

    async def _find_peer(self) -> None:
        deadline = time.monotonic() + self.plan.wait_s
        while time.monotonic() < deadline:
            if await self._exchange(FIND_EVERY_S) is not None:
                return
        raise NetcheckError(
            f"no answer from the {self.plan.peer} end of {self.plan.link} within "
            f"{self.plan.wait_s:g} s (is `idhil netcheck ... --site {self.plan.peer}` running?)")

    async def _series(self) -> list[clock_sync.OffsetSample]:
        """One series of ping/pong round trips (those answered in time)."""
        samples = []
        for _ in range(self.plan.pings):
            s = await self._exchange(PING_TIMEOUT_S)
            if s is not None:
                samples.append(s)
            await asyncio.sleep(PING_GAP_S)
        if not samples:
            raise NetcheckError(f"the {self.plan.peer} end stopped answering pings")
        return samples

    async def _probe(self) -> tuple[int, Netem, dict[str, Any]]:
        p = self.plan
        link, plane = p.link, self.plane
        netem = Netem(lambda b: plane.send(link, b), LoopScheduler(), p.delay_ms, p.lost,
                      RELEASE_ALLOWANCE_NS)
        start = time.time_ns() + int(START_MARGIN_S * 1e9)
        # No spin before the deadlines: a probe's origin is stamped when it goes, so the
        # clock's own lateness (a timerfd sleep's 0.1 ms or so) costs nothing, and a spin would
        # hold up the releases of the emulated network that fall due meanwhile.
        clock = FixedStepClock(ClockConfig(dt_s=p.dt_s, spin_s=0.0, overrun="catchup"),
                               start_wall_ns=start, steps=p.steps)
        async with contextlib.aclosing(clock.ticks()) as ticks:
            async for k in ticks:
                origin = time.time_ns()
                netem.submit(k, self.wire.probe(k, origin), origin)
        if p.delay_ms is not None:
            # The emulated network still holds the last samples: wait for it to let them go.
            deadline = time.monotonic() + float(np.max(p.delay_ms)) / 1e3 + 2.0
            while (len(netem.release_late_ns) + netem.dropped < netem.sent
                   and time.monotonic() < deadline):
                await asyncio.sleep(0.01)
        await plane.drain(1.0)
        return start, netem, clock.stats().as_dict()

    async def _close(self, end: End) -> Ack:
        deadline = time.monotonic() + self.plan.wait_s
        payload = self.wire.end(end)
        while time.monotonic() < deadline:
            self.plane.send(self.plan.link, payload)
            with contextlib.suppress(TimeoutError):
                return await asyncio.wait_for(self._acks.get(), END_EVERY_S)
        raise NetcheckError(f"the {self.plan.peer} end did not acknowledge the end of the run "
                            f"within {self.plan.wait_s:g} s")


class MeasureEnd(_End):
    """The link's receiver: answers pings, holds and logs probes, measures at the end."""

    def __init__(self, plane: DataPlane, wire: Wire, back: str, peer: str, wait_s: float = 60.0,
                 say: Say = _quiet, linger_s: float = LINGER_S) -> None:
        super().__init__(plane, wire, say)
        self.back = back
        self.peer = peer
        self.wait_s = wait_s
        self.linger_s = linger_s
        self.receiver = self._fresh_receiver()
        self._heard = asyncio.Event()
        self._last_heard = 0.0
        self._ends: asyncio.Queue[End] = asyncio.Queue()
        self._sessions: set[int] = set()

    def _follow(self, session: int) -> bool:
        """Whether a message of `session` belongs to the run followed; a session not heard of
        before is a new probe run, followed from scratch."""
        if session == self.wire.session and self._sessions:
            return True
        if session in self._sessions:
            return False
        if self.receiver.arrivals().step.size:
            self.say(f"a new probe run from the {self.peer} end: starting over")
        self._sessions.add(session)
        self.wire = replace(self.wire, session=session)
        self.receiver = self._fresh_receiver()
        while not self._ends.empty():
            self._ends.get_nowait()
        return True

    def take(self, session: int, msg: Message, arrival_ns: int) -> None:
        if not self._follow(session):
            self.drops.drop("session")
            return
        self._last_heard = time.monotonic()
        self._heard.set()
        if isinstance(msg, Ping):
            pong = Pong(msg.id, msg.t1, arrival_ns, time.time_ns())
            self.plane.send(self.back, self.wire.pong(pong))
        elif isinstance(msg, Envelope):
            verdict = self.receiver.offer(msg, arrival_ns)
            if verdict not in (ACCEPTED, REORDERED):
                self.drops.drop(verdict)
        elif isinstance(msg, End):
            self._ends.put_nowait(msg)
        else:
            self.drops.drop("kind")

    def _fresh_receiver(self) -> Receiver:
        # This end has no step of its own to hold a probe's tag against: the window is open
        # (the tag must still be >= 0 and not below its sequence number).
        return Receiver((0.0,) * self.wire.values, rules=AcceptRules(sys.maxsize),
                        refuse_duplicates=False)  # a duplicate is what the path did

    async def run(self) -> Measurement:
        self.plane.attach(self.deliver)
        try:
            self.say(f"waiting for the {self.peer} end (at most {self.wait_s:g} s)")
            try:
                await asyncio.wait_for(self._heard.wait(), self.wait_s)
            except TimeoutError:
                raise NetcheckError(f"nothing from the {self.peer} end within {self.wait_s:g} s "
                                    f"(is `idhil netcheck ... --site {self.peer}` running?)"
                                    ) from None
            self.say(f"the {self.peer} end is there; measuring")
            end = await self._await_end()
            m = measure(self.receiver.arrivals(), end, self.drops.total)
            ack = self.wire.ack(m.ack())
            self.plane.send(self.back, ack)
            with contextlib.suppress(TimeoutError):
                while True:  # our ack was lost if the end comes again
                    await asyncio.wait_for(self._ends.get(), self.linger_s)
                    self.plane.send(self.back, ack)
            await self.plane.drain(1.0)
        finally:
            self.plane.detach()
        return m

    async def _await_end(self) -> End:
        while True:
            with contextlib.suppress(TimeoutError):
                return await asyncio.wait_for(self._ends.get(), 1.0)
            if time.monotonic() - self._last_heard > self.wait_s:
                raise NetcheckError(f"the {self.peer} end went silent for {self.wait_s:g} s "
                                    "before the end of its run")
