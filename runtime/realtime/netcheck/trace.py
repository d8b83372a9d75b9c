"""What a netcheck measured at the receiving end: each sent sample's one-way delay or its loss,
the summary of them, and the delay trace CSV a campaign replays.

The receiving end holds its arrivals in a link receiver (links.receiver) as a site does: every
arrival is logged with its step tag and raw delay (arrival minus origin, no offset yet, since
the offset is known only once the sender's closing message brings it), and one that arrives
after a newer sample is counted as reordered. A sample's delay is that of its first arrival,
less the clocks' offset at the instant it was sent (offset.OffsetBracket); a sample that
never arrived before the end is lost.

Jitter is the standard deviation of the one-way delay. A delay that comes out negative (only
possible when the offset's error exceeds the path's delay, on a LAN) is kept as measured in
the summary and written as 0 ms in the trace, which holds only delays that can be replayed;
the summary counts them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from idhil.runtime.links.stats import ArrivalLog
from idhil.runtime.realtime.netcheck.offset import OffsetBracket, asymmetry_caveat, offset_line
from idhil.runtime.realtime.netcheck.wire import Ack, End


@dataclass(frozen=True)
class Measurement:
    """One probe run as the receiving end saw it."""

    dt_s: float
    delay_ms: np.ndarray  # per sent sample k: one-way delay of its first arrival, NaN = lost
    reordered: int  # arrivals older than the sample already held
    rejected: int  # envelopes refused (malformed, another campaign, an impossible tag)
    offset: OffsetBracket

    @property
    def lost(self) -> np.ndarray:
        return np.isnan(self.delay_ms)

    def summary(self) -> dict[str, Any]:
        d = self.delay_ms[~self.lost]
        n = self.delay_ms.size
        lost = n - d.size

        def fig(f: Any) -> float | None:  # None (JSON null) when nothing arrived
            return float(f(d)) if d.size else None

        return {
            "samples": n,
            "dt_s": self.dt_s,
            "duration_s": n * self.dt_s,
            "received": int(d.size),
            "lost": int(lost),
            "loss": lost / n if n else 0.0,
            "reordered": self.reordered,
            "rejected": self.rejected,
            "delay_ms": {
                "mean": fig(np.mean), "std": fig(np.std), "min": fig(np.min),
                "p50": fig(lambda x: np.percentile(x, 50)),
                "p99": fig(lambda x: np.percentile(x, 99)), "max": fig(np.max),
            },
            "negative_delays": int(np.count_nonzero(d < 0)),
            "clock_offset": self.offset.as_dict(),
        }

    def ack(self) -> Ack:
        s = self.summary()
        d = {k: math.nan if v is None else v for k, v in s["delay_ms"].items()}
        return Ack(s["received"], s["lost"], s["reordered"], d["mean"], d["p99"], d["std"])


def measure(arrivals: ArrivalLog, end: End, rejected: int = 0) -> Measurement:
    """The run's per-sample delays from the receiver's raw arrival log and the sender's end
    message (how many were sent, when, and the clock offset around it)."""
    n = end.sent
    raw_ms, _ = arrivals.per_step(n)
    bracket = end.offset
    sent_at = end.start_ns + np.arange(n, dtype=float) * end.dt_ns
    return Measurement(end.dt_ns / 1e9, raw_ms - bracket.offset_ns(sent_at) / 1e6,
                       int(np.count_nonzero(~arrivals.accepted)), rejected, bracket)


def write_trace(path: Path, delay_ms: np.ndarray) -> Path:
    """A `delay_ms` trace CSV (sim.network.load_trace): one row per sent sample, an empty cell
    for a lost one, negative delays as 0 (module docstring)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = ["" if math.isnan(d) else f"{max(d, 0.0):.3f}" for d in delay_ms]
    path.write_text("delay_ms\n" + "\n".join(rows) + "\n", encoding="utf-8")
    return path


def table(s: dict[str, Any]) -> str:
    """The summary as a few lines for a person (ms unless named)."""
    d = s["delay_ms"]
    lines = [f"{s['samples']} samples at {s['dt_s'] * 1e3:g} ms ({s['duration_s']:g} s)"]
    if s["received"]:
        lines.append(f"one-way delay  mean {d['mean']:.2f}  p50 {d['p50']:.2f}  "
                     f"p99 {d['p99']:.2f}  max {d['max']:.2f}  std (jitter) {d['std']:.2f} ms"
                     + asymmetry_caveat(d["mean"], s["clock_offset"]))
    else:
        lines.append("one-way delay  no probe arrived")
    lines.append(f"loss           {s['lost']} of {s['samples']} ({s['loss']:.2%})  "
                 f"reordered {s['reordered']}  rejected {s['rejected']}")
    lines.append(f"clock offset   {offset_line(s['clock_offset'])}")
    return "\n".join(lines)
