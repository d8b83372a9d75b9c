"""Feedforward trajectories agree step by step and run-wide; the guard falls back."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from idhil.ilc import feedforward
from idhil.ilc.feedforward import Additive, AgeAware
from idhil.ilc.law import RunData
from idhil.ilc.learner import Guard, Learner, state_arrays, state_from_arrays
from idhil.ilc.ql_law import p_law


@given(st.lists(st.integers(1, 30), min_size=5, max_size=60), st.floats(-5, 5))
def test_online_correction_equals_the_vectorised_trajectory(ages, rest):
    n = len(ages)
    rng = np.random.default_rng(n)
    ff = AgeAware(rng.normal(size=n), rng.normal(size=n), rest)
    age = np.array(ages)
    traj = ff.for_hold(age)
    online = [ff.correction(k, ff.value_at(k - int(age[k]))) for k in range(n)]
    assert np.array_equal(online, traj)  # the same floats, step by step or for the run
    add = Additive(rng.normal(size=n))
    assert np.array_equal([add.correction(k) for k in range(n)], add.for_hold(age))


def test_feedforward_round_trips_through_arrays():
    trajs = {"a": Additive(np.arange(4.0)), "b": AgeAware(np.ones(4), np.zeros(4), 2.0)}
    back = feedforward.from_arrays(feedforward.to_arrays(trajs))
    assert np.array_equal(back["a"].u, trajs["a"].u)
    assert back["b"].rest == 2.0 and np.array_equal(back["b"].c_hat, np.ones(4))


def run_with_error(e: np.ndarray) -> RunData:
    return RunData(e, np.zeros(e.size), np.ones(e.size, dtype=int), np.zeros(e.size))


def test_guard_falls_back_to_the_best_trajectory_and_cuts_the_gain():
    lr = Learner("x", p_law(1.0), Guard(margin=0.02, gain_factor=0.5))
    st0 = lr.start(3)
    st1 = lr.learn(st0, run_with_error(np.ones(3)), system_e=1.0, label="iteration 0")
    assert np.allclose(st1.law.arrays["u"], 1.0)
    st2 = lr.learn(st1, run_with_error(np.ones(3)), system_e=1.03, label="iteration 1")
    assert np.allclose(st2.law.arrays["u"], 0.0)  # the trajectory of the best run (run 0)
    assert st2.law.gain == pytest.approx(0.5)
    assert "iteration 1" in st2.events[-1] and "exceeds best" in st2.events[-1]
    st3 = lr.learn(st2, run_with_error(np.ones(3)), system_e=1.0, label="iteration 2")
    assert np.allclose(st3.law.arrays["u"], 0.5)  # learning again, at half the gain


def test_the_guard_also_falls_back_when_e_over_the_internet_signals_rises_past_its_margin():
    """E over all signals within its 2 % while E over the Internet signals rises 30 % above
    its own best: back to the best run's trajectory, gain halved; a rise within the wider
    margin (+15 %) is learned from as usual."""
    lr = Learner("x", p_law(1.0), Guard(margin=0.02, gain_factor=0.5, internet_margin=0.2))
    st1 = lr.learn(lr.start(3), run_with_error(np.ones(3)), 1.0, "iteration 0", 1.0)
    st2 = lr.learn(st1, run_with_error(np.ones(3)), 0.9, "iteration 1", 0.7)
    ok = lr.learn(st2, run_with_error(np.ones(3)), 0.91, "iteration 2", 0.8)
    assert np.allclose(ok.law.arrays["u"], 3.0) and not ok.events
    back = lr.learn(st2, run_with_error(np.ones(3)), 0.905, "iteration 2", 0.91)
    assert np.allclose(back.law.arrays["u"], 1.0)  # the trajectory of the best run (run 1)
    assert back.law.gain == pytest.approx(0.5)
    assert "E over the Internet signals" in back.events[-1]
    off = Learner("x", p_law(1.0), Guard(margin=0.02, gain_factor=0.5, internet_margin=0.0))
    assert not off.learn(off.learn(off.learn(off.start(3), run_with_error(np.ones(3)), 1.0,
                                             "", 1.0), run_with_error(np.ones(3)), 0.9, "",
                                   0.7), run_with_error(np.ones(3)), 0.905, "", 0.91).events


def test_a_run_with_the_best_internet_e_yet_is_learned_from_though_e_rose():
    """E over all signals 10 % above its best while E over the Internet signals is the best
    yet (a discrete event moved back to the zero-delay run's step): learned from, no event;
    without the Internet guard the E guard falls back as before."""
    lr = Learner("x", p_law(1.0), Guard(margin=0.02, gain_factor=0.5, internet_margin=0.2))
    st1 = lr.learn(lr.start(3), run_with_error(np.ones(3)), 1.0, "iteration 0", 1.0)
    st2 = lr.learn(st1, run_with_error(np.ones(3)), 0.9, "iteration 1", 0.7)
    kept = lr.learn(st2, run_with_error(np.ones(3)), 0.99, "iteration 2", 0.6)
    assert np.allclose(kept.law.arrays["u"], 3.0) and not kept.events
    assert kept.best_e == pytest.approx(0.9) and kept.best_internet_e == pytest.approx(0.6)
    again = lr.learn(kept, run_with_error(np.ones(3)), 0.99, "iteration 3", 0.65)
    assert np.allclose(again.law.arrays["u"], 1.0)  # not the best yet: back to run 1's
    off = Learner("x", p_law(1.0), Guard(margin=0.02, gain_factor=0.5, internet_margin=0.0))
    o2 = off.learn(off.learn(off.start(3), run_with_error(np.ones(3)), 1.0, "", 1.0),
                   run_with_error(np.ones(3)), 0.9, "", 0.7)
    assert "exceeds best" in off.learn(o2, run_with_error(np.ones(3)), 0.99, "", 0.6).events[-1]


def test_learner_state_round_trips_through_arrays():
    lr = Learner("x", p_law(0.7))
    st = lr.learn(lr.start(5, 1.5), run_with_error(np.arange(5.0)), 2.0, "", 0.5)
    back = state_from_arrays(state_arrays(st))
    assert back.best_internet_e == 0.5
    assert np.array_equal(back.law.arrays["u"], st.law.arrays["u"])
    assert back.best_e == st.best_e and back.learned == 1 and back.law.rest == 1.5
    assert np.array_equal(back.best.arrays["u"], st.best.arrays["u"])
