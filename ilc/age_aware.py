"""The age-aware law (beyond the paper): learn the sender's trajectory, not the error.

The receiver holds, at step k, a sample that left the sender a(k) steps ago; it knows a(k)
from the step tags. If it knew the sender's trajectory c it would add c(k) - c(k - a(k)) and
apply exactly c(k), whatever the delay was. It learns an estimate c_hat of c from earlier
runs' records and adds

    u(k) = c_hat(k) - c_hat(k - a(k)) + w(k)

so jitter, spikes and loss (which change a(k) from run to run) stop being non-repeatable
error; only the change of the sender's trajectory between runs remains, and that shrinks as
the coupled system settles. Update after run m:

    c_hat <- c_hat + gamma (c_sender^m - c_hat)               (gamma = sender_gain)
    w     <- Q( w + kr * e_pred )                               (kr = residual_kp)

where e_pred is the error run m would have had with the new c_hat: the residual that the
trajectory estimate does not explain (e.g. receiver-side limits) and which a P law learns.
gamma < 1 averages measurement noise of the sender over runs, and damps the run-to-run
iteration where the delayed loop is sensitive: the estimate's error eta = c_hat - c* obeys
eta^{m+1} ~ (1 - gamma S_d) eta^m per frequency, with S_d the sensitivity of the loop as
delayed by the network, so a strongly resonant loop needs a smaller gamma (on the case study
gamma = 0.8 converges up to ~100 ms mean delay: docs/decisions.md#age-aware). The residual
learner (kr) is off by default: in the case study it only chases the non-repeatable part.

The first learning takes `first_gain` of the gain: before two runs nothing shows how the
delayed loop answers a learned change, and where it is sensitive (a ringing loop, delays of
several hundred ms) the full step made run 1 worse than run 0 (docs/decisions.md#first-gain).

On a rig that never repeats a run exactly, `noise_aware` learns per frequency only the share
of the innovation that repeats (ilc.noise_gain): the loop's gain where the innovation is what
repeats, a falling, averaging gain where it is noise and run-to-run variation. A run that
brings its own gain profile (`RunData.gain_profile`: a value riding along a signal, learned
with the signal's gain) is learned with that one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from idhil.ilc import convergence, gain_profile, noise_gain, qfilter
from idhil.ilc.feedforward import AgeAware
from idhil.ilc.law import LawState, RunData


@dataclass(frozen=True)
class AgeAwareLaw:
    residual_kp: float = 0.0
    sender_gain: float = 0.8
    q_cutoff_hz: float = 0.0
    dt: float = 0.01
    adaptive: bool = False  # learn gamma per frequency from the runs (ilc.gain_profile)
    noise_aware: bool = False  # learn only what repeats (ilc.noise_gain)
    first_gain: float = 1.0  # share of the gain of the first learning (module docstring)
    name: str = "age"

    def initial(self, n: int, rest: float) -> LawState:
        return LawState({"c_hat": np.full(n, rest), "w": np.zeros(n)}, rest=rest)

    def learn(self, state: LawState, run: RunData) -> LawState:
        g = state.gain
        if "innovation" not in state.arrays:
            g *= self.first_gain  # nothing shows yet how the loop answers a learned change
        n = run.sender.size
        c_hat = state.arrays["c_hat"][:n]
        innovation = run.sender - c_hat
        arrays: dict[str, np.ndarray] = {}
        f = gain_profile.frequencies(self.dt)
        profile = np.full(f.size, self.sender_gain)
        if self.adaptive:
            loop = state.arrays.get("gain_profile", profile)
            # What was applied between the two runs: the loop's profile, or the share of it
            # the noise-aware gain let through.
            applied = g * state.arrays.get("learning_gain", loop)
            prev = state.arrays.get("innovation")
            profile = loop
            if prev is not None and prev.size == n and np.any(prev):
                profile = gain_profile.estimate(prev, innovation, applied, self.dt, keep=loop)
            arrays["gain_profile"] = profile
        if run.gain_profile is not None:
            profile = run.gain_profile
        elif self.noise_aware:
            profile = self._noise_aware(state, run, innovation, profile, arrays, g)
        if self.adaptive and g != state.gain and state.gain:
            # The next gain estimate needs the share of the gain this learning applied.
            arrays["learning_gain"] = arrays.get("learning_gain", profile) * (g / state.gain)
        if self.adaptive or self.noise_aware or run.gain_profile is not None:
            arrays["learning_profile"] = profile  # what this learning applied, times g
            new_c_hat = c_hat + g * gain_profile.apply(innovation, profile, self.dt)
        else:
            new_c_hat = c_hat + g * self.sender_gain * innovation
        delta = np.append(new_c_hat - c_hat, 0.0)  # slot -1: the rest value does not move
        k = np.arange(n)
        j = k - run.age.astype(np.int64)
        j = np.where(j < 0, -1, j)
        e_pred = run.error - (delta[:n] - delta[j])
        w = state.arrays["w"][:n] + g * self.residual_kp * e_pred
        arrays.update({
            "c_hat": new_c_hat,
            "w": qfilter.apply(w, self.q_cutoff_hz, self.dt),
            "innovation": innovation,  # for the run-to-run check and the gain profile
        })
        return replace(state, arrays=arrays)

    def _noise_aware(self, state: LawState, run: RunData, innovation: np.ndarray,
                     loop: np.ndarray, arrays: dict[str, np.ndarray], g: float) -> np.ndarray:
        """The gain per frequency that learns what repeats (ilc.noise_gain); keeps what the
        next run's estimate needs in `arrays`."""
        prev = state.arrays.get("prev_sender")
        noise = state.arrays.get("noise_density")
        scatter = noise_gain.margin(innovation.size)
        used = None
        if prev is not None and prev.size == run.sender.size:
            pair = noise_gain.pair_density(run.sender, prev, self.dt)
            noise = noise_gain.noise_density(pair, noise)
            used = noise
            last_pair = state.arrays.get("pair_density")
            if last_pair is not None:
                used = np.minimum(noise, pair * noise_gain.falling(pair, last_pair, scatter))
            arrays["pair_density"] = pair
        carried = state.arrays.get("carried", np.zeros(loop.size))
        if noise is not None:
            arrays["noise_density"] = noise
        if used is None:
            used = (noise if noise is not None
                    else noise_gain.white_prior(run.sender, self.dt))  # this learning's alone
        k = noise_gain.gain(loop, noise_gain.psd(innovation, self.dt), used, carried, scatter)
        arrays["carried"] = noise_gain.carried_after(carried, g * k)
        arrays["prev_sender"] = run.sender.copy()
        arrays["learning_gain"] = k
        return k

    def feedforward(self, state: LawState) -> AgeAware:
        return AgeAware(state.arrays["c_hat"], state.arrays["w"], state.rest)

    def learning_response(self, freqs_hz: np.ndarray, dt: float, gain: float) -> np.ndarray:
        """L of the residual learner (the c_hat part is a trajectory estimate, not a
        feedback on the error)."""
        return np.full(np.shape(freqs_hz), gain * self.residual_kp, dtype=complex)

    def q_response(self, freqs_hz: np.ndarray, dt: float) -> np.ndarray:
        return qfilter.response(freqs_hz, self.q_cutoff_hz, dt)

    def check(
        self, state: LawState, run: RunData, previous: RunData | None, dt: float
    ) -> convergence.Check:
        """The innovation nu = sender - c_hat should shrink run to run by |1 - gamma S_d|:
        measured from two successive innovations once there are two, before that the nominal
        |1 - gamma| of a loop the delay barely disturbs (S_d = 1)."""
        prev = state.arrays.get("innovation")
        current = run.sender - state.arrays["c_hat"][: run.sender.size]
        if prev is not None and prev.size == current.size and np.any(prev):
            chk = convergence.successive(prev, current, dt)
            if np.any(chk.trusted):
                return chk
        f = convergence.frequencies(dt)
        factor = np.full(f.size, abs(1.0 - state.gain * self.sender_gain))
        return convergence.Check(f, factor, np.ones(f.size, bool), "nominal")
