"""Whether a run may be learned from, by declared rules, the same for both clocks.

A run is **aborted** (recorded, never learned from) when a site ended it (trip, device fault,
signal, e-stop, operator) or when a coupling link held nothing fresh for longer than
`run.abort_stale_s`: a link that delivers nothing at all counts, from step 0. A run that ran
to the end is **degraded** when a site missed steps, began a step later than
`realtime.degraded_late_s` (a stall: its overdue steps ran late, back to back), or a link
lost more than `realtime.degraded_loss` of its samples; a degraded run is not learned from
either, unless `ilc.learn_from_degraded`. The reason is one line naming the site or link.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from idhil.runtime.records.run_record import RunRecord


@dataclass(frozen=True)
class VerdictRules:
    abort_stale_steps: int
    degraded_loss: float
    learn_from_degraded: bool = False
    degraded_late_s: float = float("inf")


def stale_reason(record: RunRecord, abort_stale_steps: int) -> str:
    for name, c in record.coupling.items():
        ran = np.isfinite(c.receiver)
        bad = np.flatnonzero(ran & (c.age > abort_stale_steps))
        if bad.size:
            k = int(bad[0])
            what = "nothing arrived" if int(c.age[k]) > k else f"stale for {int(c.age[k])} steps"
            return f"link {name}: {what} at t={k * record.dt:.2f} s"
    return ""


def degraded_reason(record: RunRecord, missed: Mapping[str, int], degraded_loss: float,
                    late: Mapping[str, float] | None = None,
                    degraded_late_s: float = float("inf")) -> str:
    """`late`: per site, how late (s) its latest-begun step began."""
    if any(missed.values()):
        return "degraded: missed steps " + ", ".join(f"{s} {v}" for s, v in missed.items() if v)
    stalled = {s: v for s, v in (late or {}).items() if v > degraded_late_s}
    if stalled:
        return "degraded: a step began late (stall) at " + ", ".join(
            f"{s} {v * 1e3:.0f} ms" for s, v in stalled.items()) + \
            f" (realtime.degraded_late_s {degraded_late_s:g} s)"
    for name, c in record.coupling.items():
        st = c.stats
        if st is not None and st.loss_share > degraded_loss:
            return f"degraded: link {name} lost {st.loss_share:.0%} of its samples"
    return ""


def verdict(
    record: RunRecord, rules: VerdictRules, site_reason: str = "",
    missed: Mapping[str, int] | None = None, late: Mapping[str, float] | None = None,
) -> str:
    """Why the run must not be learned from, or "". `site_reason`: a site's own abort;
    `late`: per site, the largest lateness of a step (s)."""
    if site_reason:
        return site_reason
    reason = stale_reason(record, rules.abort_stale_steps)
    if reason:
        return reason
    reason = degraded_reason(record, missed or {}, rules.degraded_loss, late,
                             rules.degraded_late_s)
    if reason and rules.learn_from_degraded:
        return ""
    return reason
