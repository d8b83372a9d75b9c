"""A noise-aware estimate of the sender's trajectory learns what repeats at the loop's gain
and keeps out, or averages over the runs, what does not: the noise it carries stays a small
share of a run's, where a fixed gain leaves sqrt(gamma / (2 - gamma)) of it in for good."""

from __future__ import annotations

import numpy as np
import pytest

from idhil.ilc import noise_gain
from idhil.ilc.age_aware import AgeAwareLaw
from idhil.ilc.law import RunData

DT = 0.01
N = 20_000
SIGMA = 100.0


def trajectory() -> np.ndarray:
    t = np.arange(N) * DT
    return 10 * SIGMA * np.sin(2 * np.pi * 0.2 * t)  # what repeats: slow, large


def learn_runs(law: AgeAwareLaw, runs: int, seed: int = 0) -> list[np.ndarray]:
    """c_hat after each of `runs` runs whose sender is the trajectory plus white noise."""
    rng = np.random.default_rng(seed)
    x = trajectory()
    st = law.initial(N, 0.0)
    out = []
    for _ in range(runs):
        sender = x + rng.normal(0.0, SIGMA, N)
        st = law.learn(st, RunData(sender, sender, np.full(N, 7), np.zeros(N)))
        out.append(st.arrays["c_hat"] - x)
    return out


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2)))


def test_the_estimate_carries_a_small_share_of_the_noise_where_a_fixed_gain_keeps_most():
    aware = learn_runs(AgeAwareLaw(sender_gain=0.8, dt=DT, noise_aware=True), 20)
    plain = learn_runs(AgeAwareLaw(sender_gain=0.8, dt=DT), 20)
    assert rms(plain[-1]) == pytest.approx(SIGMA * np.sqrt(0.8 / 1.2), rel=0.1)
    assert max(rms(a) for a in aware[3:]) < 0.3 * SIGMA  # the trajectory learned by then


def test_what_repeats_is_learned_at_the_loops_gain_from_the_first_run():
    first = learn_runs(AgeAwareLaw(sender_gain=0.8, dt=DT, noise_aware=True), 1)[0]
    # one run in: 20 % of the slow trajectory left (gain 0.8), and little of the noise taken
    slow = np.convolve(first, np.ones(101) / 101, mode="same")
    assert rms(slow[200:-200]) == pytest.approx(0.2 * rms(trajectory()), rel=0.1)
    assert rms(first - slow) < 0.3 * SIGMA


def test_the_gain_is_the_loops_on_what_repeats_and_kalmans_on_noise():
    loop = np.full(3, 0.8)
    noise = np.array([1.0, 1.0, 1.0])
    density = np.array([1000.0, 1.0, 1.0])  # bin 0 all trajectory, bins 1, 2 all noise
    carried = np.array([0.0, 0.0, 1.0])
    k = noise_gain.gain(loop, density, noise, carried)
    assert k[0] == pytest.approx(0.8 * 0.999)
    assert k[1] == 0.0  # nothing carried, nothing to average
    assert k[2] == pytest.approx(0.5)  # as much noise carried as a run brings: halve it
    assert noise_gain.carried_after(np.array([1.0]), np.array([0.5]))[0] == pytest.approx(0.5)


def test_the_noise_density_is_half_that_of_two_runs_difference_and_never_grows():
    rng = np.random.default_rng(3)
    a, b = rng.normal(0, SIGMA, N), rng.normal(0, SIGMA, N)
    r = noise_gain.noise_density(noise_gain.pair_density(a, b, DT), None)
    white = SIGMA**2 * 2 * DT  # one-sided density of white noise of variance sigma^2
    assert np.median(r) == pytest.approx(white, rel=0.1)
    lower = np.full(r.size, white / 10)
    assert np.all(noise_gain.noise_density(noise_gain.pair_density(a, b, DT), lower) <= lower)


def test_a_bound_that_falls_from_pair_to_pair_is_progress_and_noise_is_not():
    """Two pairs of runs of the same noise: their bounds scatter but do not fall, so R stays
    as bounded; a repeatable change that shrinks five times from pair to pair (a learning
    loop's progress) falls 25 x in density, and that fall is taken."""
    rng = np.random.default_rng(5)
    runs = [rng.normal(0, SIGMA, N) for _ in range(3)]
    scatter = noise_gain.margin(N)
    first = noise_gain.pair_density(runs[1], runs[0], DT)
    second = noise_gain.pair_density(runs[2], runs[1], DT)
    assert np.all(noise_gain.falling(second, first, scatter) == 1.0)
    t = np.arange(N) * DT
    change = np.sin(2 * np.pi * 0.3 * t) * 100 * SIGMA
    shrinking = noise_gain.falling(noise_gain.psd(change / 5, DT), noise_gain.psd(change, DT),
                                   scatter)
    band = noise_gain.psd(change, DT) > 1e-3 * noise_gain.psd(change, DT).max()
    assert np.allclose(shrinking[band], 1 / 25, rtol=0.01)
