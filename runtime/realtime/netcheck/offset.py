"""The two clocks' offset over a probe run, from the exchanges that bracket it.

One-way delay is arrival (receiver's clock) minus origin (sender's clock) minus the offset
between the clocks. The sender estimates the offset NTP-style (clocks.clock_sync: four
timestamps per ping/pong round trip through the same data plane as the probes, but not
through the emulated network; the least disturbed, minimum-RTT exchange of each series is
kept) just before the run and just after it, and the offset at any instant in between is the
straight line through the two (a clock drifts at a steady rate over minutes).

How far the estimate can be off: the exchange assumes the two directions take equally long;
whatever their asymmetry, the error is at most half the round trip kept, so the larger of the
two half round trips bounds every interpolated offset, hence every one-way delay's systematic
error. Random timestamping error is far below it (microseconds).

`--clock system` (`system_bound_ns`): the two hosts' clocks are kept synchronised by the lab
(PTP, chrony, NTP) within a bound the user gives (`--clock-bound-ms`); the offset is taken as
0 and its error as that bound, which on an asymmetric path can be far tighter than half a
round trip. The ping/pong estimate is still made and reported beside it, for comparison.

Whenever the bound exceeds a tenth of the mean one-way delay, the figures carry the caveat
(`asymmetry_caveat`): the mean may be off by up to the bound, e.g. a path of 30 ms one way and
0 ms back reads 15 ms each way under the ping/pong estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from idhil.runtime.clocks.clock_sync import OffsetEstimate

METHOD = (
    "NTP-style four-timestamp ping/pong through the same data plane as the probes (not "
    "through the emulated network), {nb} exchanges before and {na} after the run, the "
    "minimum-RTT exchange of each kept, offset interpolated linearly between the two; error "
    "bound: half the larger kept round trip (path asymmetry)"
)


SYSTEM_METHOD = (
    "system clocks taken as synchronised (offset 0) within the bound the user gave "
    "(--clock system --clock-bound-ms); error bound: that bound"
)
CAVEAT_SHARE = 0.1  # the caveat is printed once the bound exceeds this share of the mean


@dataclass(frozen=True)
class OffsetBracket:
    """Receiver clock minus sender clock, estimated before and after the probe run; with
    `system_bound_ns` > 0 taken as 0 within that bound instead (the estimate kept beside)."""

    before: OffsetEstimate
    after: OffsetEstimate
    rtt_p50_ns: int = 0  # median round trip of all the exchanges: the path's own, both ways
    system_bound_ns: int = 0  # > 0: `--clock system`, the user's bound on the clocks' offset

    @property
    def system(self) -> bool:
        return self.system_bound_ns > 0

    def offset_ns(self, t_ns: np.ndarray) -> np.ndarray:
        """The offset (ns, float) at sender-clock instants t_ns, on the line through the two
        estimates (their mean if they were taken at the same instant); 0 with system clocks."""
        b, a = self.before, self.after
        t = np.asarray(t_ns, dtype=float)
        if self.system:
            return np.zeros(t.shape)
        if a.at_ns == b.at_ns:
            return np.full(t.shape, (a.offset_ns + b.offset_ns) / 2.0)
        slope = (a.offset_ns - b.offset_ns) / (a.at_ns - b.at_ns)
        return b.offset_ns + slope * (t - b.at_ns)

    @property
    def estimate_error_ns(self) -> float:
        """Bound on the ping/pong estimate's error anywhere in the bracket: half the larger
        round trip."""
        return max(self.before.rtt_ns, self.after.rtt_ns) / 2.0

    @property
    def error_ns(self) -> float:
        """Bound on the offset's error: the user's with system clocks, else the estimate's."""
        return float(self.system_bound_ns) if self.system else self.estimate_error_ns

    @property
    def drift_ppm(self) -> float:
        """How fast the offset moved between the two estimates (us per s)."""
        if self.system:
            return 0.0
        span = self.after.at_ns - self.before.at_ns
        return (self.after.offset_ns - self.before.offset_ns) / span * 1e6 if span else 0.0

    @property
    def drift_error_ppm(self) -> float:
        """Bound on the drift's error: the two offsets' error bounds over the span between
        them (a short run on a quiet LAN sees noise here, not drift)."""
        span = self.after.at_ns - self.before.at_ns
        if self.system:  # two offsets each within the bound
            return 2.0 * self.system_bound_ns / span * 1e6 if span else math.inf
        return (self.before.rtt_ns + self.after.rtt_ns) / 2.0 / span * 1e6 if span else math.inf

    def as_dict(self) -> dict[str, Any]:
        estimated = (self.before.offset_ns + self.after.offset_ns) / 2e6
        out = {
            "method": SYSTEM_METHOD if self.system else METHOD.format(
                nb=self.before.samples, na=self.after.samples),
            "clock": "system" if self.system else "ping/pong",
            "offset_ms": 0.0 if self.system else estimated,
            "error_ms": self.error_ns / 1e6,
            "drift_ppm": self.drift_ppm,
            "drift_error_ppm": self.drift_error_ppm,
            "rtt_p50_ms": self.rtt_p50_ns / 1e6,
            "before": self.before.as_dict(),
            "after": self.after.as_dict(),
        }
        if self.system:
            out["estimated"] = {"offset_ms": estimated,
                                "error_ms": self.estimate_error_ns / 1e6}
        return out


def offset_line(c: dict[str, Any]) -> str:
    """One line for a person from `OffsetBracket.as_dict()`."""
    if c.get("clock") == "system":
        e = c["estimated"]
        return (f"0 ms +- {c['error_ms']:.3f} ms (system clocks taken as synchronised within "
                f"the bound given; the ping/pong estimate beside it: {e['offset_ms']:+.3f} +- "
                f"{e['error_ms']:.3f} ms, round trip p50 {c['rtt_p50_ms']:.3f} ms)")
    return (f"{c['offset_ms']:+.3f} ms +- {c['error_ms']:.3f} ms, drift {c['drift_ppm']:+.1f} "
            f"+- {c['drift_error_ppm']:.1f} ppm (min-RTT ping/pong before and after the run; "
            f"round trip p50 {c['rtt_p50_ms']:.3f} ms)")


def asymmetry_caveat(mean_ms: float | None, c: dict[str, Any]) -> str:
    """What to append to a mean one-way delay whose clock bound exceeds a tenth of it ("" if
    it does not): the mean may be off by up to the bound."""
    bound = c["error_ms"]
    if mean_ms is None or not math.isfinite(mean_ms) or bound <= CAVEAT_SHARE * abs(mean_ms):
        return ""
    if c.get("clock") == "system":
        return f" (may be off by up to +-{bound:.2f} ms: the clocks' offset is only known to that)"
    return (f" (may be off by up to +-{bound:.2f} ms: the ping/pong offset assumes equal delays "
            "both ways, and a path of 30 ms one way and 0 back reads 15 ms; a lab-synchronised "
            "clock bounds it tighter: --clock system --clock-bound-ms B)")
