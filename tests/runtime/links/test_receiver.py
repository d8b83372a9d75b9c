"""A receiver holds the newest plausible sample and refuses what cannot be true."""

from __future__ import annotations

import pytest

from idhil.runtime.links.envelope import Envelope
from idhil.runtime.links.receiver import (
    ACCEPTED,
    CONFLICT,
    DUPLICATE,
    FORGERY,
    REORDERED,
    AcceptRules,
    Receiver,
)
from idhil.runtime.links.stats import link_stats


def env(seq: int, step: int, *values: float, origin: int = 0) -> Envelope:
    return Envelope(1, 0, 2, seq, step, origin, values or (1.0,))


def receiver(**kw) -> Receiver:
    return Receiver((0.0,), stale_steps=5, rules=AcceptRules(3, ((-10.0, 10.0),)), **kw)


def test_the_newest_by_sequence_number_is_held_and_an_older_one_counted_as_reordered():
    rx = receiver()
    rx.read(20)
    assert rx.offer(env(10, 10, 5.0), 1_000_000) == ACCEPTED
    assert rx.offer(env(9, 9, 4.0), 2_000_000) == REORDERED
    assert rx.values == (5.0,) and rx.step == 10 and rx.age(20) == 10
    log = rx.arrivals()
    assert log.step.tolist() == [10, 9] and log.accepted.tolist() == [True, False]
    assert log.delay_ms.tolist() == [1.0, 2.0]


def test_per_step_a_samples_delay_is_that_of_its_first_arrival_and_a_missing_one_is_lost():
    rx = receiver()
    rx.read(5)
    for seq, arrival_ms in ((0, 4), (2, 6), (2, 9), (1, 7)):  # 2 duplicated, 1 overtaken
        rx.offer(env(seq, seq), arrival_ms * 1_000_000)
    delay, lost = rx.arrivals().per_step(4)
    assert delay[:3].tolist() == [4.0, 7.0, 6.0]  # the duplicate does not rewrite 2's delay
    assert lost.tolist() == [False, False, False, True]


def test_delays_are_corrected_by_the_clock_offset_between_the_sites():
    rx = receiver(clock_offset_ns=3_000_000)  # receiver's clock 3 ms ahead of the sender's
    rx.offer(env(0, 0, origin=10_000_000), 20_000_000)
    assert rx.last_delay_ms == pytest.approx(7.0)


@pytest.mark.parametrize(("seq", "step", "value", "why"), [
    (2**64 - 1, 2**62, 1.0, "step_window"),   # the forged sample of issue 10
    (5, 5 + 1 + 3 + 1, 1.0, "step_window"),   # one step beyond the window
    (0, -1, 1.0, "step_window"),
    (6, 5, 1.0, "seq_window"),                 # more samples than steps
    (5, 5, 500e3, "range"),
    (5, 5, -11.0, "range"),
])
def test_what_cannot_be_true_is_refused_and_changes_nothing(seq, step, value, why):
    rx = receiver()
    rx.read(5)
    assert rx.offer(env(seq, step, value), 0) == why
    assert rx.step == -1 and rx.values == (0.0,) and rx.arrivals().step.size == 0


def test_the_window_follows_the_receivers_own_step():
    rx = receiver()
    rx.read(5)
    assert rx.offer(env(9, 9), 0) == ACCEPTED  # 5 + 1 + 3: the edge of the window
    assert rx.age(9) == 0 and rx.read(7) == 0  # a tag ahead of the step is as fresh as can be


def test_a_link_that_delivers_nothing_grows_stale_like_one_that_stopped():
    rx = receiver()
    assert rx.age(0) == 1 and not rx.stale(4)
    assert rx.stale(5)  # age 6 > 5: nothing ever arrived
    rx.read(5)
    rx.offer(env(5, 5), 0)
    assert not rx.stale(10) and rx.stale(11)


def test_a_sample_ahead_of_what_its_senders_clock_can_have_reached_is_refused():
    # Issue 24: a plausible forgery tagged a few steps ahead won over the genuine samples in
    # every step. On the wall clock the bound is the sender's clock, not our own step: a
    # receiver that runs late (its step behind) still takes what the sender did send.
    start = 1_000_000_000
    rx = Receiver((0.0,), rules=AcceptRules(2, start_ns=start, dt_ns=10_000_000))
    rx.read(3)  # we are late: at step 3 while the clock says 50
    at_50 = start + 50 * 10_000_000 + 1
    assert rx.offer(env(50, 50), at_50) == ACCEPTED
    assert rx.offer(env(52, 52), at_50) == ACCEPTED  # within the clock-sync allowance
    assert rx.offer(env(53, 53), at_50) == "step_window"


def test_a_sample_that_conflicts_with_one_offered_for_its_step_or_seq_is_refused():
    rx = receiver()
    rx.read(20)
    assert rx.offer(env(10, 10, 5.0), 1) == ACCEPTED
    assert rx.offer(env(10, 10, 5.0), 2) == DUPLICATE  # the network's duplicate: identical
    assert rx.offer(env(10, 10, 6.0), 3) == CONFLICT  # same step, other value
    assert rx.offer(env(9, 10, 5.0), 4) == CONFLICT  # same step, other sequence number
    assert rx.offer(env(10, 12, 5.0), 5) == CONFLICT  # a sequence number used for step 10
    assert rx.values == (5.0,) and rx.step == 10
    assert CONFLICT in FORGERY and "range" not in FORGERY


def test_a_replayed_sample_is_counted_as_a_duplicate_and_kept_out_of_the_delay_figures():
    """A captured sample sent again 1.7 s later: discarded, and the link's delay statistics
    are those of the genuine arrivals (p99 and max of 2 ms, not 1700)."""
    import numpy as np

    rx = receiver()
    rx.read(9)
    for seq in range(10):
        assert rx.offer(env(seq, seq, origin=seq * 10_000_000), seq * 10_000_000 + 2_000_000
                        ) == ACCEPTED
    assert rx.offer(env(3, 3, origin=30_000_000), 1_730_000_000) == DUPLICATE
    assert rx.values == (1.0,) and rx.step == 9  # the replay changed nothing held
    held = np.arange(10)
    st = link_stats(10, held, rx.arrivals(), 0.01, 5)
    assert st.received == 10 and st.delay_max_ms == st.delay_p99_ms == 2.0
