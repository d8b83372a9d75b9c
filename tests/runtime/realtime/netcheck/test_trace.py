"""What the measuring end makes of its arrivals: each sent sample's one-way delay (first
arrival, less the interpolated clock offset) or its loss, the summary, and a trace CSV that
the campaign's loader reads back."""

import math
import sys

import numpy as np
import pytest

from idhil.runtime.clocks.clock_sync import OffsetEstimate
from idhil.runtime.links.receiver import AcceptRules, Receiver
from idhil.runtime.realtime.netcheck.offset import OffsetBracket
from idhil.runtime.realtime.netcheck.trace import measure, table, write_trace
from idhil.runtime.realtime.netcheck.wire import End, Wire
from idhil.sim.network import load_trace

MS = 1_000_000
START = 1_760_000_000_000_000_000
DT = 100 * MS
# The receiver's clock is 2 ms ahead of the sender's before the run and 2.3 ms after it.
BRACKET = OffsetBracket(OffsetEstimate(2 * MS, MS // 2, 32, START - 500 * MS),
                        OffsetEstimate(2_300_000, 400_000, 32, START + 1000 * MS))
END = End(6, DT, START, BRACKET)
WIRE = Wire.of("lab", "P_batt_des")
# (step, one-way delay in ms) in arrival order: 1 overtaken by 2, 3 lost, 4 twice, and 5
# whose delay is below the offset's error (it comes out negative).
ARRIVALS = [(0, 40.0), (2, 30.0), (1, 55.0), (4, 41.0), (4, 50.0), (5, -0.3)]


def received():
    rx = Receiver((0.0,), rules=AcceptRules(sys.maxsize), refuse_duplicates=False)
    verdicts = []
    for k, delay in ARRIVALS:
        origin = START + k * DT + 50_000  # stamped 50 us after its deadline
        offset = float(BRACKET.offset_ns(np.array([START + k * DT]))[0])
        arrival = origin + round(offset + delay * MS)
        _, probe = WIRE.read(WIRE.probe(k, origin))
        verdicts.append(rx.offer(probe, arrival))
    return rx, verdicts


def test_each_sample_gets_its_first_arrivals_delay_less_the_offset_at_its_send_instant():
    rx, verdicts = received()
    assert verdicts == ["", "", "reordered", "", "reordered", ""]
    m = measure(rx.arrivals(), END, rejected=1)
    expected = [40.0, 55.0, 30.0, math.nan, 41.0, -0.3]
    np.testing.assert_allclose(m.delay_ms, expected, atol=1e-3)  # 50 us: the stamp's lag
    assert list(m.lost) == [False, False, False, True, False, False]


def test_the_summary_counts_loss_reordering_and_what_the_trace_cannot_hold():
    rx, _ = received()
    s = measure(rx.arrivals(), END, rejected=1).summary()
    got = np.array([40.0, 55.0, 30.0, 41.0, -0.3])
    assert (s["samples"], s["received"], s["lost"], s["reordered"], s["rejected"]) == (6, 5, 1,
                                                                                      2, 1)
    assert s["loss"] == pytest.approx(1 / 6)
    assert s["duration_s"] == pytest.approx(0.6)
    d = s["delay_ms"]
    assert d["mean"] == pytest.approx(got.mean(), abs=1e-3)
    assert d["std"] == pytest.approx(got.std(), abs=1e-3)
    assert (d["min"], d["max"]) == (pytest.approx(-0.3, abs=1e-3), pytest.approx(55, abs=1e-3))
    assert d["p50"] == pytest.approx(40.0, abs=1e-3)
    assert s["negative_delays"] == 1
    assert s["clock_offset"]["error_ms"] == pytest.approx(0.25)
    lines = table(s)
    assert "p99" in lines and "1 of 6" in lines and "reordered 2" in lines and "+- 0.250" in lines


def test_the_trace_loads_with_the_campaigns_loader_lost_as_nan_negative_as_zero(tmp_path):
    rx, _ = received()
    m = measure(rx.arrivals(), END)
    path = write_trace(tmp_path / "sub" / "t.csv", m.delay_ms)
    assert path.read_text().splitlines()[:5] == ["delay_ms", "40.000", "55.000", "30.000", ""]
    np.testing.assert_allclose(load_trace(path), [40.0, 55.0, 30.0, math.nan, 41.0, 0.0],
                               atol=1e-3)


def test_a_run_where_nothing_arrived_is_all_loss_and_no_delay_figures():
    rx = Receiver((0.0,), rules=AcceptRules(sys.maxsize), refuse_duplicates=False)
    m = measure(rx.arrivals(), END)
    s = m.summary()
    assert (s["received"], s["lost"], s["loss"]) == (0, 6, 1.0)
    assert all(v is None for v in s["delay_ms"].values())
    assert m.ack().received == 0 and math.isnan(m.ack().mean_ms)
    assert "no probe arrived" in table(s)
