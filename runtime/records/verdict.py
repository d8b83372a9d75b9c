"""Whether a run may be learned from, by declared rules, the same for both clocks.

A run is **aborted** (recorded, never learned from) when a site ended it (trip, device fault,
signal, e-stop, operator) or when a coupling link held nothing fresh for longer than
`run.abort_stale_s`: a link that delivers nothing at all counts, from step 0. A run that ran
to the end is **degraded** when a site missed steps, began a step later than
`realtime.degraded_late_s` (a stall: its overdue steps ran late, back to back), or a link
lost more than `realtime.degraded_loss` of its samples; a degraded run is not learned from
either, unless `ilc.learn_from_degraded`. The reason is one line naming the site or link.

The verdict goes into each site's MCAP file once the coordinator has decided it
(`record_verdict`): a foxglove.Log event of kind `aborted`, `degraded` or `complete` and a
metadata record `idhil.verdict`, so a file opened in Foxglove says whether its run counted,
even when the run was judged after the site had closed the file (a link stale for too long).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError

from idhil.runtime.links.receiver import FORGERY
from idhil.runtime.records.mcap import append_event
from idhil.runtime.records.run_record import RunRecord

log = logging.getLogger(__name__)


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


def forgery_reason(drops: Mapping[str, Mapping[str, int]]) -> str:
    """Why a run whose sites refused samples no genuine sender makes (links.receiver.FORGERY:
    a step beyond the sender's clock, a sequence beyond its step, a conflict with a sample
    already taken) is not learned from, or "". `drops`: per site, its refusals by reason."""
    seen = {site: {r: n for r, n in d.items() if r in FORGERY and n}
            for site, d in drops.items()}
    seen = {site: d for site, d in seen.items() if d}
    if not seen:
        return ""
    what = "; ".join(f"{site} " + ", ".join(f"{n} {r}" for r, n in sorted(d.items()))
                     for site, d in sorted(seen.items()))
    return f"samples no genuine sender makes were refused ({what}): not learned from"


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


def outcome(reason: str) -> str:
    """The verdict in a word: "complete" (learned from), "degraded" or "aborted"."""
    if not reason:
        return "complete"
    return "degraded" if reason.startswith("degraded") else "aborted"


def record_verdict(path: Path, site: str, iteration: int, reason: str) -> None:
    """Append run `iteration`'s verdict (`reason` as `verdict` gave it, "" for a complete
    run) to the MCAP file `path` the site wrote and closed (records.mcap.append_event)."""
    word = outcome(reason)
    learned = word == "complete"
    cause = (f"run {iteration} {'learned from' if learned else 'not learned from'}"
             + (f": {reason}" if reason else "") + " (the coordinator's verdict)")
    now = time.time_ns()
    meta = {"outcome": word, "reason": reason, "learned_from": str(learned).lower(),
            "iteration": str(iteration), "decided_by": "coordinator",
            "decided_at_ns": str(now)}
    try:
        append_event(path, now, word, cause, site, ("idhil.verdict", meta), verdict=word)
    except (OSError, ValueError, KeyError, McapError) as exc:  # the run's record stands
        log.warning("run %d: the verdict could not be appended to %s: %s", iteration, path,
                    exc)
