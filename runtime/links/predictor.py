"""What a receiver applies of the samples it holds: the newest as it is, or a prediction.

A sample that left the sender a(k) steps ago is a(k) steps old when it is applied; holding it
(zero-order hold) applies the sender's value of a(k) steps ago. A predictor applies instead

    c_pred(k) = c(j) + G(k) (R - c(j))

with j the held sample's step tag and R a second point the receiver has, by kind:

- `extrapolate`: R = c(jp), the sample held before (tag jp < j), and
  G = -gain min(k - j, max_steps) / (j - jp): the line through the two samples, followed
  for the held one's age (gain 1: the whole slope);
- `forecast`: R = f(j), a value riding along the sample: the sender's own forecast of what it
  will send `horizon` steps after j (sites that can, like the vehicle, step their model
  ahead), and G = min(k - j, max_steps) / horizon: the receiver moves along the line from
  the held value to the forecast by the held sample's age.

Both use only what the receiver has at step k: the samples it held, their step tags and what
rode along them. G depends only on the step tags, so lockstep computes it for a whole run
from its schedule (`weights`), a real-time receiver step by step (`weight`); the two agree
exactly. The learned correction (ilc.feedforward) adds what the prediction misses of the
sender's learned trajectory, the same prediction applied to the learned trajectories.

Extrapolating amplifies what is not smooth (noise, steps) and rings with a loop that rings;
a forecast from the sender's own model does not, and cuts both what a delay does on the first
run and the ringing of a stiff loop (docs/decisions.md#predictor).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("hold", "extrapolate", "forecast")


@dataclass(frozen=True)
class Predictor:
    kind: str = "hold"
    gain: float = 1.0  # extrapolate: share of the slope followed
    horizon: int = 1  # forecast: steps ahead the sender's forecast is for
    max_steps: int = 30  # a prediction never looks further ahead than this
    forecast: str = ""  # forecast: the value riding along that carries it

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"predictor kind '{self.kind}' is not one of {', '.join(KINDS)}")
        if self.kind == "forecast" and (self.horizon < 1 or not self.forecast):
            raise ValueError("a forecast predictor needs a horizon >= 1 and a riding value")

    @property
    def active(self) -> bool:
        return self.kind != "hold" and not (self.kind == "extrapolate" and self.gain == 0.0)

    def weight(self, k: int, j: int, jp: int) -> float:
        """G(k) for a held sample tagged j (the one before: jp; -1 for none)."""
        if j < 0 or not self.active:
            return 0.0
        h = min(k - j, self.max_steps)
        if self.kind == "forecast":
            return h / self.horizon
        if jp < 0 or j <= jp:
            return 0.0
        return -self.gain * h / (j - jp)

    def weights(self, held: np.ndarray, prev: np.ndarray) -> np.ndarray:
        """G(k) for every step of a run, from the held and previous step tags."""
        n = held.size
        if not self.active:
            return np.zeros(n)
        h = np.minimum(np.arange(n) - held, self.max_steps)
        if self.kind == "forecast":
            return np.where(held >= 0, h / self.horizon, 0.0)
        ok = (prev >= 0) & (held > prev)
        span = np.where(ok, held - prev, 1)
        return np.where(ok, -self.gain * h / span, 0.0)


HOLD = Predictor()


def apply(held: float, weight: float, other: float) -> float:
    """c(j) + G (R - c(j)), the one formula both clocks use."""
    return held + weight * (other - held) if weight else held
