"""Feedforward trajectories: what a receiving site adds to the value it holds.

The receiver applies c_receiver(k) = held(k) + u(k). Two kinds of u:

- `Additive`: a fixed trajectory u(k), learned by the P, PD and Q-L laws (eq. 6, 7, 18).
- `AgeAware`: u(k) = c_hat(k) - c_hat(k - a(k)) + w(k). The receiver knows the age a(k) in
  steps of the sample it holds (from the step tags), and c_hat is the sender's trajectory
  learned from earlier runs, so it adds the change the sender's signal went through while the
  held sample travelled, whatever the delay was this time; w is a learned residual. Before
  the first sample arrives the receiver holds the sender's rest value, and c_hat of a step
  before 0 is that rest value.

A receiver may predict rather than hold (runtime.links.predictor). The age-aware correction
then adds what that prediction misses of the learned trajectory: the caller makes the same
prediction from the learned trajectories (`value_at`, `values_at`) that the receiver makes
from the samples, `held_hat`, and u(k) = c_hat(k) - held_hat(k) + w(k). What reaches the
receiver is c_hat(k) plus the *predicted* innovation, not the delayed one. Without a
predictor held_hat(k) = c_hat(k - a(k)), the correction above.

Both answer one step at a time (`correction`, for the real-time receiver) and for a whole run
at once (`trajectory`, for lockstep); the two agree exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Additive:
    u: np.ndarray

    kind = "additive"

    # Twin of for_hold() (whole run): tests/ilc/test_feedforward_learner.py keeps them equal.
    def correction(self, k: int, held_hat: float = 0.0) -> float:
        return float(self.u[k]) if 0 <= k < self.u.size else 0.0

    # Twin of correction() (per step): tests/ilc/test_feedforward_learner.py keeps them equal.
    def for_hold(self, age: np.ndarray) -> np.ndarray:
        """u(k) for a receiver that holds the newest sample (no predictor), of age a(k)."""
        return self.trajectory(np.asarray(age, dtype=float))

    def trajectory(self, held_hat: np.ndarray) -> np.ndarray:
        n = held_hat.size
        out = np.zeros(n)
        m = min(n, self.u.size)
        out[:m] = self.u[:m]
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        return {"u": self.u}


@dataclass(frozen=True)
class AgeAware:
    c_hat: np.ndarray
    w: np.ndarray
    rest: float = 0.0

    kind = "age-aware"

    def value_at(self, j: int) -> float:
        """c_hat(j): the rest value before step 0, the last value past the end."""
        if j < 0:
            return self.rest
        if j >= self.c_hat.size:
            return float(self.c_hat[-1])
        return float(self.c_hat[j])

    def values_at(self, j: np.ndarray) -> np.ndarray:
        ext = np.append(self.c_hat, self.rest)  # index -1 -> rest value
        return ext[np.minimum(np.maximum(j, -1), self.c_hat.size - 1)]

    # Twin of correction() (per step): tests/ilc/test_feedforward_learner.py keeps them equal.
    def for_hold(self, age: np.ndarray) -> np.ndarray:
        """u(k) for a receiver that holds the newest sample (no predictor), of age a(k)."""
        k = np.arange(age.size)
        return self.trajectory(self.values_at(k - np.asarray(age, dtype=np.int64)))

    # Twin of for_hold() (whole run): tests/ilc/test_feedforward_learner.py keeps them equal.
    def correction(self, k: int, held_hat: float) -> float:
        """u(k) when the receiver's prediction of c_hat is held_hat."""
        if not 0 <= k < self.c_hat.size:
            return 0.0
        return self.value_at(k) - held_hat + float(self.w[k])

    def trajectory(self, held_hat: np.ndarray) -> np.ndarray:
        n = held_hat.size
        m = min(n, self.c_hat.size)
        out = np.zeros(n)
        out[:m] = self.c_hat[:m] - held_hat[:m] + self.w[:m]
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        return {"c_hat": self.c_hat, "w": self.w, "rest": np.array(self.rest)}


Feedforward = Additive | AgeAware


def to_arrays(trajectories: dict[str, Feedforward]) -> dict[str, np.ndarray]:
    """Per signal its kind and arrays, flat, for an .npz archive."""
    arrays: dict[str, np.ndarray] = {}
    for name, ff in trajectories.items():
        arrays[f"{name}/kind"] = np.array(ff.kind)
        for key, arr in ff.arrays().items():
            arrays[f"{name}/{key}"] = arr
    return arrays


def from_arrays(raw: dict[str, np.ndarray]) -> dict[str, Feedforward]:
    names = sorted({k.split("/")[0] for k in raw})
    out: dict[str, Feedforward] = {}
    for n in names:
        kind = str(raw[f"{n}/kind"])
        if kind == "additive":
            out[n] = Additive(raw[f"{n}/u"])
        elif kind == "age-aware":
            out[n] = AgeAware(raw[f"{n}/c_hat"], raw[f"{n}/w"], float(raw[f"{n}/rest"]))
        else:
            raise ValueError(f"signal {n} has unknown feedforward kind '{kind}'")
    return out
