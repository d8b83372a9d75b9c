"""The clock offset over a probe run: the line through the estimates before and after it,
with the error bound (half the larger round trip) and the drift they show."""

import numpy as np
import pytest

from idhil.runtime.clocks.clock_sync import OffsetEstimate
from idhil.runtime.realtime.netcheck.offset import OffsetBracket, asymmetry_caveat, offset_line

S = 10**9


def test_the_offset_in_between_lies_on_the_line_through_the_two_estimates():
    # receiver clock 1 ms ahead at t = 0, 2 ms ahead 100 s later: 10 ppm
    b = OffsetBracket(OffsetEstimate(1_000_000, 600_000, 32, 0),
                      OffsetEstimate(2_000_000, 400_000, 30, 100 * S))
    assert b.offset_ns(np.array([0, 50 * S, 100 * S])) == pytest.approx([1e6, 1.5e6, 2e6])
    assert b.drift_ppm == pytest.approx(10.0)
    assert b.error_ns == 300_000  # half the larger round trip
    assert b.drift_error_ppm == pytest.approx((600_000 + 400_000) / 2 / 100 / 1e3)


def test_estimates_taken_at_one_instant_give_their_mean():
    b = OffsetBracket(OffsetEstimate(100, 10, 1, 5), OffsetEstimate(300, 10, 1, 5))
    assert b.offset_ns(np.array([0, 10**12])) == pytest.approx([200, 200])
    assert b.drift_ppm == 0.0


def test_the_summary_says_how_the_offset_was_estimated_and_how_well():
    b = OffsetBracket(OffsetEstimate(-2_500_000, 800_000, 32, 0),
                      OffsetEstimate(-2_498_000, 700_000, 29, 60 * S), rtt_p50_ns=1_100_000)
    d = b.as_dict()
    assert "minimum-RTT" in d["method"] and "32 exchanges before and 29 after" in d["method"]
    assert "half the larger kept round trip" in d["method"]
    assert d["offset_ms"] == pytest.approx(-2.499)
    assert d["error_ms"] == pytest.approx(0.4)
    assert d["before"]["rtt_ms"] == pytest.approx(0.8)
    assert d["rtt_p50_ms"] == pytest.approx(1.1)
    assert "-2.499 ms +- 0.400 ms" in offset_line(d) and "p50 1.100 ms" in offset_line(d)


def test_system_clocks_are_taken_as_synchronised_within_the_bound_given():
    b = OffsetBracket(OffsetEstimate(-7_500_000, 30_000_000, 32, 0),
                      OffsetEstimate(-7_400_000, 30_000_000, 32, 60 * S), rtt_p50_ns=30_000_000,
                      system_bound_ns=1_000_000)
    assert b.offset_ns(np.array([0, 30 * S])) == pytest.approx([0.0, 0.0])
    assert b.error_ns == 1_000_000 and b.drift_ppm == 0.0
    d = b.as_dict()
    assert d["clock"] == "system" and d["offset_ms"] == 0.0 and d["error_ms"] == 1.0
    assert "--clock-bound-ms" in d["method"]
    assert d["estimated"] == {"offset_ms": pytest.approx(-7.45), "error_ms": 15.0}
    assert offset_line(d).startswith("0 ms +- 1.000 ms (system clocks taken as synchronised")
    assert "estimate beside it: -7.450 +- 15.000 ms" in offset_line(d)


@pytest.mark.parametrize(("mean_ms", "bound_ns", "clock", "said"), [
    (16.0, 15_300_000, "ping/pong", "a path of 30 ms one way and 0 back reads 15 ms"),
    (16.0, 1_500_000, "ping/pong", ""),  # within a tenth of the mean: nothing to say
    (16.0, 1_700_000, "ping/pong", "may be off by up to +-1.70 ms"),
    (30.0, 1_000_000, "system", ""),
    (5.0, 1_000_000, "system", "the clocks' offset is only known to that"),
    (None, 1_000_000, "system", ""),  # nothing arrived: no mean to qualify
])
def test_the_asymmetry_caveat_rides_with_a_mean_the_bound_exceeds_a_tenth_of(
        mean_ms, bound_ns, clock, said):
    system = bound_ns if clock == "system" else 0
    rtt = 2 * bound_ns if clock == "ping/pong" else 100_000
    b = OffsetBracket(OffsetEstimate(0, rtt, 8, 0), OffsetEstimate(0, rtt, 8, S),
                      system_bound_ns=system)
    caveat = asymmetry_caveat(mean_ms, b.as_dict())
    assert (said in caveat) if said else caveat == ""
