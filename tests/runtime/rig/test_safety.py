"""The safety supervisor by its declared rules: clamps and rates, the stale-input watchdog's
hold -> ramp -> trip, the heartbeat, plausibility, and a trip that is final. Every bound is a
time: a stretch of steps without a readback trips only once the readback is older than the
bound, however many steps ran meanwhile (a site catching up after a stall)."""

from __future__ import annotations

import math

import pytest

from idhil.runtime.rig.safety import SetpointLimit, Supervisor, Watchdog

DT = 0.01
WD = Watchdog(stale_s=0.055, hold_s=0.03, ramp_s=0.04, heartbeat_s=0.025)
MS = 1_000_000  # ns


def supervisor(plausible=None) -> Supervisor:
    lim = SetpointLimit("I", lo=-30.0, hi=120.0, max_rate_per_s=5000.0, safe=0.0)
    return Supervisor("cycler", (lim,), DT, WD, plausible)


def test_a_command_outside_its_range_or_rate_is_clamped_and_the_clamp_recorded():
    sup = supervisor()
    assert sup.command(0, (500.0,), 0) == (50.0,)  # 5000 A/s over 10 ms from 0 A
    for k in range(1, 5):
        sup.command(k, (500.0,), 0)
    assert sup.last == (120.0,)  # the range
    assert sup.command(5, (-100.0,), 0) == (70.0,)  # the rate holds on the way down too
    clamps = [e for e in sup.events if e.kind == "clamp"]
    assert clamps and clamps[0].fields == {"name": "I", "wanted": 500.0, "sent": 50.0}


def test_a_stale_input_holds_then_ramps_to_the_safe_value_then_trips():
    sup = supervisor()
    for k in range(10):
        sup.command(k, (5.0 * (k + 1),), 0)  # reach 50 A within the rate limit
    assert sup.last == (50.0,)
    got = [sup.command(10 + i, (90.0,), age_ms / 1e3)
           for i, age_ms in enumerate(range(50, 150, 10))]
    # 50 ms: within the 55-ms bound, live; 60..80: hold the last; 90..120: ramp from 90 A
    # over 40 ms (an eighth, three eighths, ... of the way); 130: past hold + ramp, trip
    assert got[0] == (90.0,)
    assert got[1:4] == [(90.0,)] * 3
    assert [round(v[0], 6) for v in got[4:8]] == [78.75, 56.25, 33.75, 11.25]
    assert got[8] == (0.0,) and sup.tripped.startswith("coupling input stale for 130 ms")
    kinds = [e.kind for e in sup.events if e.kind != "clamp"]
    assert kinds == ["hold", "ramp", "trip"]


def test_a_fresh_input_during_the_hold_resumes_normal_commands():
    sup = supervisor()
    sup.command(0, (5.0,), 0)
    assert sup.command(1, (9.0,), 0.07) == (5.0,)  # holding
    assert sup.command(2, (9.0,), 0) == (9.0,)
    assert not sup.tripped


def test_no_readback_for_longer_than_the_heartbeat_trips():
    sup = supervisor()
    sup.readback(0, (3.3, 0.0), 0)
    sup.readback(1, None, 10 * MS)
    sup.readback(2, None, 25 * MS)  # exactly the bound: not older than it
    assert not sup.tripped
    sup.readback(3, None, 26 * MS)
    assert sup.tripped == "no readback for 26 ms (heartbeat 25 ms)"


def test_a_stall_caught_up_in_many_steps_trips_only_past_the_bound_in_time():
    sup = supervisor()
    sup.readback(0, (3.3, 0.0), 0)
    for k in range(1, 100):  # 99 overdue steps run back to back within 20 ms
        sup.readback(k, None, k * MS // 5)
    assert not sup.tripped
    sup.readback(100, (3.3, 0.0), 21 * MS)  # the readback came: the heartbeat starts anew
    sup.readback(101, None, 45 * MS)
    assert not sup.tripped
    sup.readback(102, None, 47 * MS)
    assert "heartbeat" in sup.tripped


def test_the_heartbeat_runs_from_the_first_step_when_no_readback_came_yet():
    sup = supervisor()
    sup.readback(0, None, 1000 * MS)
    sup.readback(1, None, 1020 * MS)
    assert not sup.tripped
    sup.readback(2, None, 1030 * MS)
    assert "heartbeat" in sup.tripped


def test_an_implausible_readback_trips():
    sup = supervisor(lambda r: "cell voltage 4.2 V" if r[0] > 3.65 else "")
    sup.readback(0, (3.3, 1.0), 0)
    assert not sup.tripped
    sup.readback(1, (4.2, 1.0), 10 * MS)
    assert sup.tripped == "implausible readback: cell voltage 4.2 V"


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_command_trips_at_once(bad):
    sup = supervisor()
    assert sup.command(0, (bad,), 0) == (0.0,)
    assert "not finite" in sup.tripped


def test_a_trip_is_final_only_safe_values_go_out_and_the_first_cause_stays():
    sup = supervisor()
    sup.command(0, (10.0,), 0)
    sup.trip(1, "emergency stop: operator", kind="estop")
    sup.trip(2, "something later")
    assert sup.command(3, (10.0,), 0) == (0.0,)
    assert sup.tripped == "emergency stop: operator"
    assert [e.kind for e in sup.events][-1] == "estop"
