"""Network emulation at the sender: delay, loss and (so) reordering, on either clock.

A sample of step k is released to the data plane at the step's deadline plus the delay drawn
for it (the draws of the run's seed and index, `sim.network`), less an allowance for what the
release itself adds on a real loop (timer wake-up, the transport); or never, if it is lost.
The scheduler says what "at" means: the wall clock on the asyncio loop in real time, virtual
time in lockstep (`links.scheduler`). Timing the release from the deadline rather than from
when the step happened to finish keeps a real-time run's arrival steps those of lockstep: a
sample with delay d is held from step k + ceil(d / dt) on, except where d lies within the
residual jitter of a step boundary. Samples with different delays overtake each other, so
reordering is what a real path with jitter does, not a separate knob.

`arrival_steps` is the same rule for a whole run at once (`links.schedule`): both round the
delay to whole nanoseconds first, so the two agree to the step.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from idhil.runtime.links.scheduler import Scheduler

RELEASE_ALLOWANCE_NS = 1_000_000  # real loop: timer wake-up rounding plus the loopback transport


def delay_ns(delay_ms: np.ndarray | float) -> np.ndarray:
    """Delays in ms as whole nanoseconds (int64)."""
    return np.round(np.asarray(delay_ms, dtype=float) * 1e6).astype(np.int64)


# Twin of Netem.submit's release rule (per sample); test_netem.py's
# test_the_release_rule_and_the_whole_run_rule_agree_to_the_step keeps them to the step.
def arrival_steps(delay_ms: np.ndarray, dt_ns: int, min_steps: int = 1) -> np.ndarray:
    """ceil(d / dt) in steps (d in whole ns), never below min_steps."""
    steps = -(-delay_ns(delay_ms) // dt_ns)
    return np.maximum(steps, min_steps)


class Netem:
    """One outbound link's emulated network: `submit` each step's sample, `send` gets it
    when the network lets it go."""

    def __init__(
        self,
        send: Callable[[bytes], None],
        scheduler: Scheduler,
        delay_ms: np.ndarray | None,
        lost: np.ndarray | None,
        allowance_ns: int = 0,
    ) -> None:
        self._send = send
        self._scheduler = scheduler
        self._delay_ns = None if delay_ms is None else delay_ns(delay_ms)
        self._lost = None if lost is None else np.asarray(lost, dtype=bool)
        self._allowance_ns = allowance_ns
        self.sent = 0
        self.dropped = 0
        self.release_late_ns: list[int] = []  # how late each release was, for the record

    # Twin of arrival_steps() (the whole run); test_netem.py's
    # test_the_release_rule_and_the_whole_run_rule_agree_to_the_step keeps them to the step.
    def submit(self, k: int, payload: bytes, deadline_ns: int) -> None:
        """Release sample k its emulated delay after step k's deadline (at once, if there is
        no emulation for step k)."""
        self.sent += 1
        if self._delay_ns is None or k >= self._delay_ns.size:
            self._send(payload)
            return
        if self._lost is not None and self._lost[k]:
            self.dropped += 1
            return
        due = deadline_ns + int(self._delay_ns[k]) - self._allowance_ns
        self._scheduler.call_at(due, lambda: self._release(payload, due))

    def _release(self, payload: bytes, due_ns: int) -> None:
        self.release_late_ns.append(self._scheduler.now_ns() - due_ns)
        self._send(payload)

    def release_stats(self) -> dict[str, float]:
        """How late releases were against their due instants (ms), and the emulated losses."""
        late = np.array(self.release_late_ns, dtype=float) / 1e6
        if late.size == 0:
            return {"emulated_lost": float(self.dropped)}
        return {"release_late_p50_ms": float(np.percentile(late, 50)),
                "release_late_p99_ms": float(np.percentile(late, 99)),
                "release_late_max_ms": float(late.max()), "emulated_lost": float(self.dropped)}
