"""Learning laws on small LTI plants with known lifted models.

A correction u added at the receiver gives e = d - P u; P's first Markov parameter is one
(relative degree 0). Theory: an update u <- Q(u + L e) converges monotonically when
|Q(1 - L P)| < 1 at every frequency, and the lifted run-to-run map Q(I - L P) gives the exact
spectral radius and 2-norm.
"""

from itertools import pairwise

import numpy as np
import pytest

from idhil.ilc import convergence
from idhil.ilc.age_aware import AgeAwareLaw
from idhil.ilc.law import RunData
from idhil.ilc.ql_law import QLLaw, p_law, pd_law

DT = 0.01
N = 400


def plant_response(h: np.ndarray, freqs: np.ndarray) -> np.ndarray:
    z = np.exp(1j * 2 * np.pi * freqs * DT)
    return sum(c * z ** (-i) for i, c in enumerate(h))


def disturbance() -> np.ndarray:
    t = np.arange(N) * DT
    return np.sin(2 * np.pi * 0.5 * t) + 0.5 * np.sin(2 * np.pi * 3 * t) * (t > 1)


def iterate(law, h: np.ndarray, runs: int, errors: list | None = None) -> list[float]:
    """Norms of e over `runs` runs of the lifted plant (the errors go to `errors`)."""
    p = convergence.toeplitz_plant(h, N)
    d = disturbance()
    state = law.initial(N, 0.0)
    norms = []
    for _ in range(runs):
        u = law.feedforward(state).for_hold(np.ones(N, dtype=int))
        e_run = RunData(sender=d, receiver=p @ u, age=np.ones(N, dtype=int), correction=u)
        norms.append(float(np.linalg.norm(e_run.error)))
        if errors is not None:
            errors.append(e_run.error)
        state = law.learn(state, e_run)
    return norms


H_SMOOTH = np.array([1.0, 0.3, -0.1])


def test_p_law_converges_monotonically_where_theory_says():
    law = p_law(0.6)
    f = convergence.frequencies(DT)
    chk = convergence.check(law, 1.0, DT, f, plant_response(H_SMOOTH, f))
    lifted = convergence.lifted(convergence.toeplitz_plant(H_SMOOTH, N), 0.6 * np.eye(N))
    assert chk.monotonic and lifted.spectral_radius < 1
    norms = iterate(law, H_SMOOTH, 25)
    assert all(b < a for a, b in pairwise(norms))
    assert norms[-1] < 1e-3 * norms[0]


def test_pd_law_converges_where_theory_says():
    law = pd_law(0.5, 0.2)
    f = convergence.frequencies(DT)
    assert convergence.check(law, 1.0, DT, f, plant_response(H_SMOOTH, f)).monotonic
    norms = iterate(law, H_SMOOTH, 25)
    assert norms[-1] < 1e-3 * norms[0]


def test_lead_of_the_delay_on_a_receiver_side_correction_diverges_and_is_flagged():
    law = QLLaw(kp=0.6, lead_steps=7, dt=DT)
    chk = convergence.nominal(law, 1.0, DT)
    assert not chk.monotonic and chk.worst > 1.5
    norms = iterate(law, np.array([1.0]), 15)
    assert norms[-1] > 10 * norms[0]


H_ROUGH = np.array([1.0, 1.5])  # |1 - kp P| > 1 near Nyquist for a plain P law


def test_q_filter_restores_monotonic_convergence_where_p_alone_cannot():
    f = convergence.frequencies(DT)
    p_plain = p_law(0.5)
    p_q = QLLaw(kp=0.5, q_cutoff_hz=5.0, dt=DT)
    assert not convergence.check(p_plain, 1.0, DT, f, plant_response(H_ROUGH, f)).monotonic
    assert convergence.check(p_q, 1.0, DT, f, plant_response(H_ROUGH, f)).monotonic
    rough = iterate(p_plain, H_ROUGH, 40)
    errors: list = []
    filtered = iterate(p_q, H_ROUGH, 40, errors)
    assert rough[-1] > rough[0]  # high-frequency content grows run after run
    # Q trades a floor (what it does not pass) for monotonic convergence toward that floor.
    gaps = [np.linalg.norm(e - errors[-1]) for e in errors[:20]]
    assert all(b < a for a, b in pairwise(gaps))
    assert filtered[-1] < 0.1 * filtered[0]


def delayed_loop(law, runs: int, gain: float = 0.3, seed: int = 0) -> list[float]:
    """A sender whose signal depends (through a first-order lag) on what the receiver
    applied, and a network with jittery ages 5-9 steps that change every run."""
    rng = np.random.default_rng(seed)
    d = disturbance() * 1000.0
    state = law.initial(N, 0.0)
    out = []
    for _ in range(runs):
        age = rng.integers(5, 10, N)
        ff = law.feedforward(state)
        corr = ff.for_hold(age)
        c = np.zeros(N)
        r = np.zeros(N)
        y = 0.0
        for k in range(N):
            c[k] = d[k] + gain * y
            j = k - age[k]
            r[k] = (c[j] if j >= 0 else 0.0) + corr[k]
            y += 0.1 * (r[k] - y)
        run = RunData(c, r, age, corr)
        out.append(float(np.linalg.norm(run.error)))
        state = law.learn(state, run)
    return out


def test_age_aware_law_cancels_jitter_where_p_law_stalls():
    p_norms = delayed_loop(p_law(0.8), 12)
    a_norms = delayed_loop(AgeAwareLaw(residual_kp=0.0), 12)
    assert p_norms[-1] / p_norms[0] > 0.1  # non-repeatable floor of the jitter
    assert a_norms[-1] / a_norms[0] < 0.01


def test_age_aware_correction_is_exact_for_a_fixed_sender():
    law = AgeAwareLaw(sender_gain=1.0)  # c_hat jumps to the sender in one update
    d = disturbance()
    held3 = np.concatenate((np.zeros(3), d[:-3]))  # baseline: the sample sent 3 steps ago
    state = law.learn(law.initial(N, 0.0), RunData(d, held3, np.full(N, 3), np.zeros(N)))
    age = np.random.default_rng(4).integers(1, 20, N)
    corr = law.feedforward(state).for_hold(age)
    k = np.arange(N)
    held = np.where(k - age >= 0, d[np.maximum(k - age, 0)], 0.0)
    assert np.allclose(held + corr, d)


@pytest.mark.parametrize("noise_aware", [False, True])
def test_the_first_learning_takes_its_share_of_the_gain_and_the_next_the_whole(noise_aware):
    """Before two runs show how the loop answers a learned change, the first step is
    first_gain of the loop's; from the second on the whole gain applies again."""
    d = disturbance()
    run = RunData(d, np.zeros(N), np.full(N, 3), np.zeros(N))
    steps = {}
    for first in (1.0, 0.5):
        law = AgeAwareLaw(sender_gain=0.8, noise_aware=noise_aware, first_gain=first)
        one = law.learn(law.initial(N, 0.0), run)
        two = law.learn(one, run)
        steps[first] = (one.arrays["c_hat"], two.arrays["c_hat"] - one.arrays["c_hat"])
    assert np.allclose(steps[0.5][0], 0.5 * steps[1.0][0])
    if not noise_aware:  # a fixed gain: the second step is 0.8 of what is left
        assert np.allclose(steps[0.5][1], 0.8 * (d - steps[0.5][0]))


def test_a_run_that_brings_its_gain_profile_is_learned_with_it():
    """A rider learns with its link's per-frequency gain, not an estimate of its own: a
    profile of 0.25 everywhere moves c_hat by a quarter of the innovation, none by nothing."""
    from idhil.ilc import gain_profile

    d = disturbance()
    f = gain_profile.frequencies(0.01)
    law = AgeAwareLaw(sender_gain=0.8, noise_aware=True, first_gain=1.0)
    for share in (0.25, 0.0):
        run = RunData(d, np.zeros(N), np.full(N, 3), np.zeros(N), np.full(f.size, share))
        state = law.learn(law.initial(N, 0.0), run)
        assert np.allclose(state.arrays["c_hat"], share * d, atol=1e-9 * np.max(np.abs(d)))
        assert np.all(state.arrays["learning_profile"] == share)


@pytest.mark.parametrize("h", [np.array([1.0, -0.4, 0.2]), np.array([0.8, 0.5])])
def test_plant_estimated_from_two_runs_matches_the_model(h):
    p = convergence.toeplitz_plant(h, 4096)
    rng = np.random.default_rng(1)
    du = rng.normal(size=4096)
    de = -(p @ du)
    f, est, trusted = convergence.estimate_plant(du, de, DT, segment=256)
    true = plant_response(h, f)
    assert trusted[1:-1].all()
    assert np.max(np.abs(est[trusted] - true[trusted])) < 0.05


def test_the_adaptive_gain_profile_slows_learning_where_the_loop_rings():
    from idhil.ilc import gain_profile

    # Two successive innovations: the 2 Hz part grew (the loop rings there), the rest shrank.
    rng = np.random.default_rng(3)
    t = np.arange(20_000) * DT
    slow = np.sin(2 * np.pi * 0.3 * t) + 0.3 * rng.normal(size=t.size) * 0.01
    ring = 0.5 * np.sin(2 * np.pi * 2.0 * t)
    before = slow + ring
    after = 0.2 * slow + 1.3 * ring  # R = 0.2 at 0.3 Hz, 1.3 at 2 Hz
    applied = np.full(gain_profile.frequencies(DT).size, 0.8)
    profile = gain_profile.estimate(before, after, applied, DT)
    f = gain_profile.frequencies(DT)
    at = lambda hz: profile[np.argmin(np.abs(f - hz))]  # noqa: E731
    assert at(2.0) < 0.55  # S_d = (1 - 1.3)/0.8 < 0: no gain helps, learn little there
    assert at(0.3) > 0.6  # S_d = 1: a gain near one is right there
    assert np.allclose(gain_profile.apply(np.ones(300), np.ones(f.size), DT), 1.0)
