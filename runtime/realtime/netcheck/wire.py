"""netcheck's messages on the wire: all in the sample envelope (links.envelope).

A probe is a coupling sample like any other (the link's signal id, seq = step = k, its origin
timestamp, zeros as many as the link's own sample carries), so it meets the path and the
checks a campaign's samples meet. The clock exchange and the closing handshake ride in the
same envelope, told apart by their signal id:

    kind   signal id of    seq      step    origin_ns          values
    probe  <link>          k        k       sent (sender)      zeros
    ping   netcheck/ping   ping id  0       t1 (sender)        (0,)
    pong   netcheck/pong   ping id  0       t1 (echoed)        (t2 - t1, t3 - t1), ns
    end    netcheck/end    sent     dt, ns  step 0's deadline  the clock-offset estimates
    ack    netcheck/ack    0        0       0                  what the receiver measured

Times in `values` are float64 nanoseconds relative to the int64 instant in the header: exact
to the nanosecond for spans under 104 days. The envelope's iteration field holds the probe
run's session, a random number the probing end draws at its start, so that the measuring end
never mixes the samples of a probing end restarted by hand with those of the one before.

Probes, pings and the end go out on the link under test; pongs and acks come back on its
return link (the case study's link the other way between the same two sites), so over a
secured broker each end publishes only on topics its site may. The campaign id is that of
`<campaign>/netcheck`: a site process of the campaign that happens to listen drops these as
another campaign's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from idhil.runtime.clocks.clock_sync import OffsetEstimate
from idhil.runtime.links.envelope import Envelope, EnvelopeError, decode, encode, name_id
from idhil.runtime.realtime.netcheck.offset import OffsetBracket

PING = name_id("netcheck/ping")
PONG = name_id("netcheck/pong")
END = name_id("netcheck/end")
ACK = name_id("netcheck/ack")
_KINDS = {PING: "ping", PONG: "pong", END: "end", ACK: "ack"}
_COUNTS = {PING: 1, PONG: 2, END: 11, ACK: 6}  # values each kind carries


@dataclass(frozen=True)
class Ping:
    id: int
    t1: int  # sent, sender's clock, ns


@dataclass(frozen=True)
class Pong:
    id: int
    t1: int  # the ping's send instant, sender's clock, ns
    t2: int  # the ping's arrival, receiver's clock, ns
    t3: int  # this pong's send instant, receiver's clock, ns


@dataclass(frozen=True)
class End:
    """The probe run is over: how many samples were sent, at which step, from when, and the
    receiver-minus-sender clock offset the sender estimated around it."""

    sent: int
    dt_ns: int
    start_ns: int  # step 0's deadline, sender's clock
    offset: OffsetBracket
    emulated_lost: int = 0


@dataclass(frozen=True)
class Ack:
    """The receiver has the run: what it measured, for the sender's own table. The delay
    figures are NaN when nothing arrived."""

    received: int
    lost: int
    reordered: int
    mean_ms: float
    p99_ms: float
    std_ms: float


Message = Envelope | Ping | Pong | End | Ack


@dataclass(frozen=True)
class Wire:
    """Encodes the messages of one probe run (`session`) between the two ends of a link, and
    decodes those of any run."""

    campaign: int  # id of "<campaign>/netcheck"
    link: int  # id of the link's signal
    values: int = 1  # values a probe carries: as many as the link's own sample
    session: int = 0

    @classmethod
    def of(cls, campaign: str, link: str, values: int = 1, session: int = 0) -> Wire:
        return cls(name_id(f"{campaign}/netcheck"), name_id(link), values, session)

    def _pack(self, signal: int, seq: int, step: int, origin_ns: int,
              values: tuple[float, ...]) -> bytes:
        return encode(Envelope(self.campaign, self.session, signal, seq, step, origin_ns,
                               values))

    def probe(self, k: int, origin_ns: int) -> bytes:
        return self._pack(self.link, k, k, origin_ns, (0.0,) * self.values)

    def ping(self, p: Ping) -> bytes:
        return self._pack(PING, p.id, 0, p.t1, (0.0,))

    def pong(self, p: Pong) -> bytes:
        return self._pack(PONG, p.id, 0, p.t1, (float(p.t2 - p.t1), float(p.t3 - p.t1)))

    def end(self, e: End) -> bytes:
        b, a = e.offset.before, e.offset.after
        values = (b.offset_ns, b.rtt_ns, b.samples, b.at_ns - e.start_ns,
                  a.offset_ns, a.rtt_ns, a.samples, a.at_ns - e.start_ns, e.offset.rtt_p50_ns,
                  e.emulated_lost, e.offset.system_bound_ns)
        return self._pack(END, e.sent, e.dt_ns, e.start_ns, tuple(float(v) for v in values))

    def ack(self, a: Ack) -> bytes:
        figures = (a.mean_ms, a.p99_ms, a.std_ms) if a.received else (0.0, 0.0, 0.0)
        return self._pack(ACK, 0, 0, 0, (float(a.received), float(a.lost), float(a.reordered),
                                         *figures))

    def read(self, payload: bytes) -> tuple[int, Message]:
        """(session, message) from `payload`; EnvelopeError (with its drop reason) for
        anything malformed, from another campaign or of no kind netcheck sends."""
        env = decode(payload)
        if env.campaign != self.campaign:
            raise EnvelopeError("campaign", "not this netcheck's campaign")
        return env.iteration, self._message(env)

    def _message(self, env: Envelope) -> Message:
        if env.signal == self.link:
            return env
        if env.signal not in _COUNTS:
            raise EnvelopeError("signal", f"signal id {env.signal} is no netcheck message")
        v = env.values
        if len(v) != _COUNTS[env.signal]:
            raise EnvelopeError("count", f"{len(v)} values for a {_KINDS[env.signal]}")
        if env.signal == PING:
            return Ping(env.seq, env.origin_ns)
        if env.signal == PONG:
            return Pong(env.seq, env.origin_ns, env.origin_ns + int(v[0]),
                        env.origin_ns + int(v[1]))
        if env.signal == END:
            t0 = env.origin_ns
            before = OffsetEstimate(int(v[0]), int(v[1]), int(v[2]), t0 + int(v[3]))
            after = OffsetEstimate(int(v[4]), int(v[5]), int(v[6]), t0 + int(v[7]))
            bound = int(v[10])
            if bound < 0:
                raise EnvelopeError("value", f"a clock bound of {bound} ns")
            return End(env.seq, env.step, t0, OffsetBracket(before, after, int(v[8]), bound),
                       int(v[9]))
        received = int(v[0])
        figures = v[3:] if received else (math.nan,) * 3
        return Ack(received, int(v[1]), int(v[2]), *figures)
