"""The safety supervisor: every command to a device passes through it, by declared rules.

Per device, per set point: a value range and a rate of change (declared limits, from config);
a command outside is clamped to them and the clamp recorded. Watchdogs:

- link staleness: the coupling sample a device's command depends on is older than
  `stale_s`: hold the last command for `hold_s`, then ramp it to the safe value over
  `ramp_s`, then trip;
- heartbeat: the device's last valid readback is older than `heartbeat_s`: trip;
- plausibility of the readback (cell voltage outside its window, torque where the speed says
  there can be none, temperature...): trip;
- an emergency stop (operator, the e-stop button, any site's supervisor): trip.

A trip caused by the device itself (a fault, no readback, an implausible one, a command that
is not a number) latches: the site raises an e-stop for every site, which only an operator
clears. A stale coupling input only ends the run: the rig is fine, the link was not.

Every bound is a time (s), judged on the monotonic clock, never a count of steps: a site that
starts late or stalls runs its overdue steps back to back (the clock's catch-up), and a count
of steps without a readback would grow by the stall's length in steps while no time passes
for the device. Only what is older than the bound, measured in seconds, trips.

A trip is final for the run: from then on only the safe values go out and the runtime puts
the device in its safe state (cycler output off, dyno to idle and standby) within one step.
Every clamp, watchdog action, trip and e-stop is an event with its cause.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass(frozen=True)
class SetpointLimit:
    name: str
    lo: float
    hi: float
    max_rate_per_s: float = math.inf  # |d value / dt| allowed
    safe: float = 0.0  # the value the watchdog ramps to


@dataclass(frozen=True)
class Watchdog:
    """The supervisor's bounds in time, s (module docstring)."""

    stale_s: float = 0.5
    hold_s: float = 0.2
    ramp_s: float = 0.5
    heartbeat_s: float = 0.5


@dataclass(frozen=True)
class Event:
    k: int
    kind: str  # clamp, hold, ramp, trip, estop
    cause: str
    fields: dict = field(default_factory=dict)
    t_ns: int = field(default_factory=time.time_ns)  # wall clock when it happened


class Supervisor:
    def __init__(
        self,
        device: str,
        limits: tuple[SetpointLimit, ...],
        dt: float,
        watchdog: Watchdog = Watchdog(),
        plausible: Callable[[tuple[float, ...]], str] | None = None,
    ) -> None:
        self.device = device
        self.limits = limits
        self.dt = dt
        self.watchdog = watchdog
        self.plausible = plausible or (lambda reading: "")
        self.last: tuple[float, ...] = tuple(lim.safe for lim in limits)
        self.tripped = ""
        self.latching = False  # the trip is about the device itself: an e-stop for everyone
        self.events: list[Event] = []
        self._ramp_from: tuple[float, ...] | None = None
        self._readback_ns: int | None = None  # when the last valid readback was taken
        self._holding = False

    @property
    def safe(self) -> tuple[float, ...]:
        return tuple(lim.safe for lim in self.limits)

    def trip(self, k: int, cause: str, kind: str = "trip", latch: bool = True) -> None:
        """Trip (once; the first cause stays). `latch`: the device itself is in question (a
        fault, no readback, an implausible one), so the site raises an e-stop that latches
        for every site; a stale coupling input only ends the run (the rig is fine)."""
        if not self.tripped:
            self.tripped = cause
            self.latching = latch
            self.events.append(Event(k, kind, f"{self.device}: {cause}"))

    def readback(self, k: int, reading: tuple[float, ...] | None, now_ns: int) -> None:
        """What the device said since the last call (None: nothing new) at `now_ns`
        (time.monotonic_ns()). The heartbeat's time runs from the first call on."""
        if reading is None:
            if self._readback_ns is None:
                self._readback_ns = now_ns
            age_s = (now_ns - self._readback_ns) / 1e9
            if age_s > self.watchdog.heartbeat_s:
                self.trip(k, f"no readback for {age_s * 1e3:.0f} ms (heartbeat "
                          f"{self.watchdog.heartbeat_s * 1e3:.0f} ms)")
            return
        self._readback_ns = now_ns
        problem = self.plausible(reading)
        if problem:
            self.trip(k, f"implausible readback: {problem}")

    def command(self, k: int, wanted: tuple[float, ...], input_age_s: float
                ) -> tuple[float, ...]:
        """The command that may go to the device at step k, given what the site wants and the
        age (s) of the coupling sample it was computed from."""
        if self.tripped:
            return self.safe
        wd = self.watchdog
        over = input_age_s - wd.stale_s
        ms = f"{input_age_s * 1e3:.0f} ms"
        if over > wd.hold_s + wd.ramp_s:
            self.trip(k, f"coupling input stale for {ms} (watchdog)", latch=False)
            return self.safe
        if over > wd.hold_s:
            if self._ramp_from is None:
                self._ramp_from = self.last
                self.events.append(Event(k, "ramp", f"{self.device}: input stale {ms}, "
                                         "ramping to the safe state"))
            frac = min((over - wd.hold_s) / wd.ramp_s, 1.0)
            target = tuple(a + (s - a) * frac for a, s in zip(self._ramp_from, self.safe))
            return self._limit(k, target)
        if over > 0:
            if not self._holding:
                self._holding = True
                self.events.append(Event(k, "hold", f"{self.device}: input stale {ms}, "
                                         "holding the last command"))
            return self.last
        self._ramp_from = None
        self._holding = False
        return self._limit(k, wanted)

    def _limit(self, k: int, wanted: tuple[float, ...]) -> tuple[float, ...]:
        out = []
        for lim, w, prev in zip(self.limits, wanted, self.last):
            v = w
            if not math.isfinite(v):
                self.trip(k, f"{lim.name} command is not finite")
                return self.safe
            if v < lim.lo or v > lim.hi:
                v = min(max(v, lim.lo), lim.hi)
            step = lim.max_rate_per_s * self.dt
            if v > prev + step:
                v = prev + step
            elif v < prev - step:
                v = prev - step
            if v != w:
                self.events.append(Event(k, "clamp", f"{self.device}: {lim.name} {w:.6g} -> "
                                         f"{v:.6g}", {"name": lim.name, "wanted": w, "sent": v}))
            out.append(v)
        self.last = tuple(out)
        return self.last
