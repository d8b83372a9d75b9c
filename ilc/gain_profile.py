"""A learning gain per frequency, measured from the runs themselves (age-aware law).

The age-aware law's innovation nu = c_sender - c_hat shrinks run to run as
nu^{m+1} ~ (1 - gamma S_d) nu^m per frequency, S_d being the sensitivity of the coupled loop
as delayed by the network. Where the delayed loop is benign (S_d ~ 1) a gain near one
converges in a run or two; near a lightly damped resonance of the delayed loop (|S_d| large,
phase far from zero) any fixed gain that is fast elsewhere overshoots. Two successive
innovations and the gain that was applied between them give S_d:

    R = S(nu^m, nu^{m+1}) / S(nu^m, nu^m),     S_d = (1 - R) / gamma^m,

and the gain that makes |1 - gamma S_d| smallest is gamma* = Re(S_d) / |S_d|^2. The profile
takes a share `safety` of it, bounded to [gamma_min, gamma_max], only where the two runs
are coherent and the innovation carries energy (elsewhere it keeps the gain it had), and is
averaged over neighbouring frequencies (the estimate scatters from bin to bin; a minimum
filter instead made the 120 ms case worse: docs/decisions.md#age-aware). It is applied as a
zero-phase filter on the innovation over the whole run (learning is between runs: nothing
need be causal).
"""

from __future__ import annotations

import numpy as np

from idhil.ilc.convergence import cross_ratio

SEGMENT = 1024


def frequencies(dt: float) -> np.ndarray:
    return np.fft.rfftfreq(SEGMENT, dt)


def estimate(
    previous: np.ndarray,
    current: np.ndarray,
    applied: np.ndarray,
    dt: float,
    gamma_min: float = 0.05,
    gamma_max: float = 1.0,
    safety: float = 0.7,
    min_coherence: float = 0.5,
    min_share: float = 0.01,
    keep: np.ndarray | None = None,
) -> np.ndarray:
    """The next gain profile (on frequencies(dt)) from two successive innovations and the
    gain `applied` between them; where the runs say nothing, `keep` (default: `applied`)."""
    keep = applied if keep is None else keep
    if previous.size < SEGMENT:
        return keep.copy()
    cr = cross_ratio(previous, current, dt, SEGMENT)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_d = (1.0 - cr.ratio) / applied
        best = np.real(s_d) / np.abs(s_d) ** 2
    # The zero-frequency bin too: the innovation's mean is learned like the rest.
    trusted = cr.trusted(min_coherence, min_share, dc=True) & np.isfinite(best)
    proposal = np.clip(safety * np.nan_to_num(best, nan=gamma_min), gamma_min, gamma_max)
    new = np.where(trusted, proposal, keep)
    kernel = np.ones(5) / 5.0
    return np.convolve(np.pad(new, 2, mode="edge"), kernel, mode="valid")


def apply(x: np.ndarray, profile: np.ndarray, dt: float) -> np.ndarray:
    """x filtered with the real, zero-phase gain `profile` (given on frequencies(dt))."""
    n = x.size
    pad = SEGMENT  # edge padding: a run starts and ends at rest, hold the ends
    xp = np.pad(x, pad, mode="edge")
    spectrum = np.fft.rfft(xp)
    gains = np.interp(np.fft.rfftfreq(xp.size, dt), frequencies(dt), profile)
    return np.fft.irfft(spectrum * gains, xp.size)[pad : pad + n]
