"""How much of an innovation to learn when part of it is noise: a gain per frequency.

A rig never repeats a run exactly: the sender's trajectory in run m is

    c^m = x + n^m

with x what repeats (what learning can cancel) and n^m what does not: sensor noise, the
run's own start SOC and temperature, the engine's torque of the day. Learning all of the
innovation nu = c^m - c_hat with the loop's gain gamma puts gamma n^m into c_hat, and the
next run's correction carries it: on a link whose error is mostly noise the error grows by
sqrt(1 + gamma^2) (docs/decisions.md#noise-aware).

Per frequency (Welch spectra of `SEGMENT` samples, as ilc.gain_profile), with R the
spectral density of n, P that of the noise c_hat itself still carries, and S_nu that of the
innovation (S_nu = |x - c_hat|^2 + P + R), the gain that estimates x - c_hat best from nu
(Wiener) is 1 - R / S_nu: near one where the innovation is mostly what repeats, near
P / (P + R) where it is noise. Learned so, with gamma the loop's gain (or its profile):

    K = max(gamma (1 - R / S_nu), p / (p + 1)),    p <- (1 - K)^2 p + K^2

with p = P / R, the noise c_hat carries relative to a run's (0 for the rest value it starts
from; kept as a ratio because it does not depend on R, which is not known at first). The
second term is the Kalman gain of a constant seen through noise: once the innovation is
noise, c_hat keeps averaging the runs (1/m), so the noise it carries falls run after run
instead of settling at what a fixed gain leaves.

R is estimated from the runs themselves (on a rig there is nothing else): the difference of
two successive senders d = c^m - c^{m-1} has spectral density 2R plus what changed between
the runs repeatably, so half of it is an upper bound of R, and the smallest seen so far is
kept. Half that density is R only once the runs no longer change repeatably: while they
do, the bound falls from pair to pair as the learning progresses (on ideal rigs, whose R is
zero, by the loop's contraction, some 25 x a run), and where a pair's bound falls far below
the last pair's (more than its scatter can explain) the learning takes R as that much below
the newest bound again: the fall is progress, noise does not shrink. Without it a noise-free
loop is learned at a gain held down by its own progress (docs/decisions.md#noise-aware). A
spectrum estimated from a run scatters (about 1 / sqrt(segments x 5 bins) of it):
where the innovation is noise, 1 - R / S_nu would then be positive in half the bins and let
noise in by chance, so the Wiener term takes R larger by three times that scatter
(`margin`). Before two runs are known, the first learning takes R as white at the level the
run's sender shows in the upper half of its band (`white_prior`): a drive cycle's repeatable
trajectories carry next to nothing above 25 Hz at 100 Hz sampling, sensor noise is flat
there; so the first run's noise is not learned, at the price of missing the part of its
run-to-run variation that is not white (the first pair of runs then measures it).
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from idhil.ilc.gain_profile import SEGMENT, frequencies

_SMOOTH = np.ones(5) / 5.0


def psd(x: np.ndarray, dt: float) -> np.ndarray:
    """Welch spectral density of x on frequencies(dt) [unit^2/Hz], smoothed over five bins."""
    nper = min(SEGMENT, x.size)
    _, s = signal.welch(x, fs=1.0 / dt, nperseg=nper, nfft=SEGMENT)
    return np.convolve(np.pad(s, 2, mode="edge"), _SMOOTH, mode="valid")


def pair_density(sender: np.ndarray, previous: np.ndarray, dt: float) -> np.ndarray:
    """Half the density of two successive senders' difference: an upper bound of R."""
    return 0.5 * psd(sender - previous, dt)


def noise_density(pair: np.ndarray, known: np.ndarray | None) -> np.ndarray:
    """R: the newest pair's bound, or `known` (the smallest so far) where that is smaller."""
    return pair if known is None else np.minimum(known, pair)


def falling(pair: np.ndarray, last_pair: np.ndarray, scatter: float) -> np.ndarray:
    """Per frequency, the factor by which the newest pair's bound fell below the last pair's
    where it fell by more than twice `scatter` (margin()), else 1: such a fall is progress of
    the learning, not noise (noise does not shrink from run to run), and the next pair will
    show less again (module docstring)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.where(last_pair > 0, pair / last_pair, 1.0)
    return np.where(q < 1.0 - 2.0 * scatter, q, 1.0)


def white_prior(sender: np.ndarray, dt: float) -> np.ndarray:
    """R taken as white at the median density of the upper half of the band of `sender`."""
    s = psd(sender, dt)
    return np.full(s.size, float(np.median(s[s.size // 2 :])))


def margin(n: int) -> float:
    """Three times the relative scatter of psd() of an n-sample run (module docstring)."""
    segments = max(1, 2 * n // SEGMENT - 1)  # Welch's half-overlapping segments
    return 3.0 / np.sqrt(segments * _SMOOTH.size)


def gain(loop_gain: np.ndarray, innovation_density: np.ndarray, noise: np.ndarray,
         carried: np.ndarray, scatter: float = 0.0) -> np.ndarray:
    """K per frequency: the loop's gain on what repeats, the Kalman gain on the noise
    (`carried`: p, the noise in c_hat relative to a run's; `scatter`: margin())."""
    with np.errstate(divide="ignore", invalid="ignore"):
        wiener = np.where(innovation_density > 0,
                          1.0 - (1.0 + scatter) * noise / innovation_density, 0.0)
    kalman = carried / (carried + 1.0)
    return np.clip(np.maximum(loop_gain * np.clip(wiener, 0.0, 1.0), kalman), 0.0, 1.0)


def carried_after(carried: np.ndarray, k: np.ndarray) -> np.ndarray:
    """p after learning with gain K: what was carried, shrunk, plus a run's noise taken in."""
    return (1.0 - k) ** 2 * carried + k**2


def bins(dt: float) -> int:
    return int(frequencies(dt).size)
