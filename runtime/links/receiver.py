"""What a receiver holds of one link: the newest plausible sample, under either clock.

Samples arrive in any order at any time. `offer` refuses what cannot be true, then keeps the
newest by sequence number (zero-order hold) and counts an older one arriving late as
reordered. What cannot be true (docs/architecture.md#safety-invariants):

- a step tag ahead of what the sender's clock can have reached when the sample arrived: on
  the wall clock (`start_ns` known) step k begins at start + k dt on every site's clock, so a
  sample tagged k cannot arrive before it, give or take `max_ahead_steps` of clock-sync
  error; in lockstep (no start instant), ahead of the receiver's own step by more than
  `max_ahead_steps`; or a negative tag;
- a sequence number above its step tag (a sender sends at most one sample per step, from
  step 0 on, so seq <= step);
- a value outside its signal's declared physical range (non-finite ones never decode);
- a sample that conflicts with one already offered for the same step or the same sequence
  number (a stream's sequence is one sender's: it sends each step once; a duplicate the
  network made is identical and counts as reordered).

Refusals other than the range are what no genuine sender makes: `FORGERY` names them, and a
run with any is not learned from (records.verdict).

A refused sample changes nothing the receiver holds; the reason goes back to the caller,
which counts it. A sample whose sequence number arrived before is a replay (or a network
duplicate): it is discarded and counted as "duplicate", and kept out of the arrival log, so
that a replay seconds later does not show as a delay of seconds in the link's statistics.
A path measurement (`idhil netcheck`), where a duplicate is what the network did, keeps them
(`refuse_duplicates=False`: logged and counted as reordered).

At step k the receiver reads the held values and their age k - step tag
(k + 1 before the first sample: a link that delivers nothing grows stale like one that
stopped). Every arrival is logged (step tag, one-way delay corrected by the estimated clock
offset between the sites, taken or not) for the record and `links.stats`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from idhil.runtime.links.envelope import Envelope
from idhil.runtime.links.stats import ArrivalLog

ACCEPTED = ""
REORDERED = "reordered"
CONFLICT = "conflict"
FORGERY = ("step_window", "seq_window", CONFLICT)  # refusals no genuine sender causes
DUPLICATE = "duplicate"


@dataclass(frozen=True)
class AcceptRules:
    """What a receiver takes: the window around its own step and each value's range."""

    max_ahead_steps: int = 5
    ranges: tuple[tuple[float, float], ...] = ()  # per value carried; () = any finite value
    start_ns: int | None = None  # the receiver's wall clock at step 0 (None: lockstep)
    dt_ns: int = 10_000_000  # the step


@dataclass
class Receiver:
    rest: tuple[float, ...]  # what is held before the first sample arrives
    stale_steps: int = 50
    clock_offset_ns: int = 0  # receiver clock minus sender clock
    refuse_duplicates: bool = True  # a sequence number seen before: a replay (docstring)
    rules: AcceptRules = field(default_factory=AcceptRules)
    values: tuple[float, ...] = ()
    step: int = -1  # step tag of the held sample (-1: none yet)
    seq: int = -1
    taken_ns: int = 0  # arrival instant of the held sample (the caller's clock; 0: none)
    now: int = -1  # the receiver's own step: the last one it read
    # The sample read before the one read now (a predictor's second point): what was held at
    # the last read that held something else.
    prev_step: int = -1
    prev_values: tuple[float, ...] = ()
    _read_step: int = -1
    _read_values: tuple[float, ...] = ()
    _steps: list[int] = field(default_factory=list)
    _delays: list[float] = field(default_factory=list)
    _taken: list[bool] = field(default_factory=list)
    # What was offered for recent steps and sequence numbers (conflict check).
    _by_step: dict[int, tuple[int, tuple[float, ...]]] = field(default_factory=dict)
    _by_seq: dict[int, int] = field(default_factory=dict)
    _seen: set[int] = field(default_factory=set)  # sequence numbers that arrived

    def __post_init__(self) -> None:
        if not self.values:
            self.values = self.rest
        self.prev_values = self._read_values = self.values

    def offer(self, env: Envelope, arrival_ns: int) -> str:
        """Take a sample if it is plausible and newer than the one held. Returns "" (taken),
        "reordered" (older than the one held, discarded), "duplicate" (its sequence number
        came before: a replay) or the reason it was refused."""
        why = self.refusal(env, arrival_ns) or self._conflict(env)
        if why:
            return why
        if self.refuse_duplicates:
            if env.seq in self._seen:
                return DUPLICATE
            self._seen.add(env.seq)
        self._steps.append(env.step)
        self._delays.append((arrival_ns - self.clock_offset_ns - env.origin_ns) / 1e6)
        if env.seq <= self.seq:
            self._taken.append(False)
            return REORDERED
        self._taken.append(True)
        self.seq, self.step, self.values = env.seq, env.step, env.values
        self.taken_ns = arrival_ns
        return ACCEPTED

    def refusal(self, env: Envelope, arrival_ns: int | None = None) -> str:
        """Why `env` cannot be true, or "" (module docstring)."""
        r = self.rules
        if r.start_ns is not None and arrival_ns is not None:
            reachable = (arrival_ns - r.start_ns) // r.dt_ns  # the sender's step at arrival
        else:
            reachable = self.now + 1
        if env.step < 0 or env.step > reachable + r.max_ahead_steps:
            return "step_window"
        if not 0 <= env.seq <= env.step:
            return "seq_window"
        for v, (lo, hi) in zip(env.values, self.rules.ranges):
            if not lo <= v <= hi:
                return "range"
        return ""

    def _conflict(self, env: Envelope) -> str:
        """CONFLICT if another sample was offered for this step or this sequence number."""
        seen = self._by_step.get(env.step)
        if seen is not None and seen != (env.seq, env.values):
            return CONFLICT
        if self._by_seq.get(env.seq, env.step) != env.step:
            return CONFLICT
        self._by_step[env.step] = (env.seq, env.values)
        self._by_seq[env.seq] = env.step
        if len(self._by_step) > 4 * max(self.stale_steps, 1):  # keep the recent ones
            for step in sorted(self._by_step)[: len(self._by_step) // 2]:
                seq, _ = self._by_step.pop(step)
                self._by_seq.pop(seq, None)
        return ""

    def read(self, k: int) -> int:
        """Mark step k as the receiver's own step; returns the held sample's age (steps),
        never below zero (a sample tagged a step ahead of this one is as fresh as can be)."""
        self.now = k
        if self.step != self._read_step:
            self.prev_step, self.prev_values = self._read_step, self._read_values
            self._read_step, self._read_values = self.step, self.values
        return max(k - self.step, 0)

    def age(self, k: int) -> int:
        """Steps since the held sample was sent (k + 1 before the first one)."""
        return max(k - self.step, 0)

    def stale(self, k: int) -> bool:
        return self.age(k) > self.stale_steps

    def arrivals(self) -> ArrivalLog:
        return ArrivalLog(np.array(self._steps, dtype=np.int64),
                          np.array(self._delays, dtype=float), np.array(self._taken, dtype=bool))

    @property
    def last_delay_ms(self) -> float:
        return self._delays[-1] if self._delays else math.nan
