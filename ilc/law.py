"""The small interface every learning law keeps: state in, trajectory out.

A law owns a `LawState` (its learned arrays and a gain scale the guard may lower), learns a
new state from one run's record of its coupling signal, and turns a state into the
feedforward the receiver applies. For the convergence check it also states its L and Q as
frequency responses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from idhil.ilc.feedforward import Feedforward


@dataclass(frozen=True)
class RunData:
    """One run as a learner sees its coupling signal, all arrays indexed by step k."""

    sender: np.ndarray  # c_sender(k)
    receiver: np.ndarray  # c_receiver(k), as applied (held + correction)
    age: np.ndarray  # age in steps of the sample held at k
    correction: np.ndarray  # u(k) that was applied
    # The per-frequency gain to learn with instead of the law's own estimate: a rider
    # learns with its link's (runtime.campaign.learning).
    gain_profile: np.ndarray | None = None

    @property
    def error(self) -> np.ndarray:
        """Eq. 1."""
        return self.sender - self.receiver


@dataclass(frozen=True)
class LawState:
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    gain: float = 1.0  # scale on the law's gains; the guard lowers it after a bad run
    rest: float = 0.0  # the sender's rest value (what is held before the first sample)


class Law(Protocol):
    name: str

    def initial(self, n: int, rest: float) -> LawState: ...

    def learn(self, state: LawState, run: RunData) -> LawState: ...

    def feedforward(self, state: LawState) -> Feedforward: ...

    def learning_response(self, freqs_hz: np.ndarray, dt: float, gain: float) -> np.ndarray:
        """L(e^{jw dt}) of the update on the error, complex, at freqs_hz."""
        ...

    def q_response(self, freqs_hz: np.ndarray, dt: float) -> np.ndarray:
        """|Q| at freqs_hz (zero phase)."""
        ...

    def check(self, state: LawState, run: RunData, previous: RunData | None, dt: float) -> Any:
        """A convergence.Check for learning from `run` (made with `state`); `previous` is the
        run before it, if any."""
        ...
