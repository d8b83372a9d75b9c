"""netcheck's messages: every kind round-trips through the sample envelope exactly, and
anything that is not this netcheck's is refused with the drop reason a counter keeps."""

import math
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from idhil.runtime.clocks.clock_sync import OffsetEstimate
from idhil.runtime.links.envelope import Envelope, EnvelopeError, encode, name_id
from idhil.runtime.realtime.netcheck.offset import OffsetBracket
from idhil.runtime.realtime.netcheck.wire import Ack, End, Ping, Pong, Wire

WIRE = Wire.of("lab", "P_batt", values=2, session=77)
NOW = 1_760_000_000_000_000_000  # ns since the epoch, 2025
DAY_NS = 86_400 * 10**9


def read(payload: bytes):
    session, msg = WIRE.read(payload)
    assert session == 77  # every message says which probe run it belongs to
    return msg


def test_a_probe_is_a_coupling_sample_of_the_links_size():
    env = read(WIRE.probe(17, NOW))
    assert isinstance(env, Envelope)
    assert (env.signal, env.seq, env.step, env.origin_ns) == (name_id("P_batt"), 17, 17, NOW)
    assert env.values == (0.0, 0.0)


@given(t1=st.integers(0, 2**62), dt2=st.integers(-30 * DAY_NS, 30 * DAY_NS),
       dt3=st.integers(0, 10**9))
def test_pong_timestamps_come_back_to_the_nanosecond(t1, dt2, dt3):
    # Clocks a month apart still give exact timestamps: spans are float64 ns, exact < 104 days.
    pong = Pong(5, t1, t1 + dt2, t1 + dt2 + dt3)
    assert read(WIRE.pong(pong)) == pong


def test_ping_end_and_ack_round_trip():
    assert read(WIRE.ping(Ping(3, NOW))) == Ping(3, NOW)
    offset = OffsetBracket(OffsetEstimate(-1_234_567, 612_345, 32, NOW - 400_000_000),
                           OffsetEstimate(-1_230_001, 598_765, 31, NOW + 60_300_000_000), 701_234)
    end = End(6000, 10_000_000, NOW, offset, emulated_lost=12)
    assert read(WIRE.end(end)) == end
    system = End(6000, 10_000_000, NOW, replace(offset, system_bound_ns=250_000))
    assert read(WIRE.end(system)).offset.system_bound_ns == 250_000  # --clock system's bound
    ack = Ack(5988, 12, 3, 70.25, 101.5, 9.75)
    assert read(WIRE.ack(ack)) == ack


def test_an_ack_of_a_run_where_nothing_arrived_carries_no_delay_figures():
    got = read(WIRE.ack(Ack(0, 300, 0, math.nan, math.nan, math.nan)))
    assert (got.received, got.lost) == (0, 300)
    assert all(math.isnan(x) for x in (got.mean_ms, got.p99_ms, got.std_ms))


@pytest.mark.parametrize(("payload", "reason"), [
    # the campaign's own coupling sample on the same topic: another campaign id
    (encode(Envelope(name_id("lab"), 0, name_id("P_batt"), 1, 1, NOW, (1.0, 0.5))), "campaign"),
    (Wire.of("other", "P_batt").probe(1, NOW), "campaign"),
    (Wire.of("lab", "P_gen").probe(1, NOW), "signal"),  # a probe of another link
    (WIRE.probe(1, NOW)[:-3], "length"),
    (b"hello", "truncated"),
    (encode(Envelope(WIRE.campaign, 0, name_id("netcheck/end"), 1, 1, NOW, (1.0,))), "count"),
])
def test_what_is_not_this_netchecks_is_refused_with_a_reason(payload, reason):
    with pytest.raises(EnvelopeError) as err:
        WIRE.read(payload)
    assert err.value.reason == reason
