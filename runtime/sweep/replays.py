"""Replays: a campaign's last feedforward in more runs, nothing learned.

Each replay is the run after the campaign's last (run m meets its own delays, sensor noise
and rig conditions, drawn from (seed, m)), made with the feedforward the campaign would
apply next, measured against its own zero-delay reference. What changes from one replay to
the next is only what does not repeat, so their scatter is the floor a law cannot go below
(runtime.campaign.floor.deviation_floor). The replays run on an in-memory twin of the
campaign: nothing is written into its folder and its learners are left as they were.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from idhil.runtime.campaign.campaign import (
    Campaign,
    reference_deviation,
    reference_differences,
)
from idhil.runtime.campaign.floor import deviation_floor
from idhil.runtime.records.run_record import RunRecord


@dataclass
class Replay:
    """One replay: its run index, its record, its zero-delay reference, its wall time [s]."""

    index: int
    record: RunRecord
    reference: RunRecord
    wall_s: float


def replay_runs(camp: Campaign, count: int) -> Iterator[Replay]:
    """`count` runs of `camp`'s next feedforward after its last run, one at a time."""
    twin = Campaign.in_memory(camp.cfg)
    twin.states = dict(camp.states)
    twin.summaries = list(camp.summaries)
    twin.baseline_norms = dict(camp.baseline_norms)
    first = camp.next_index
    for m in range(first, first + count):
        t0 = time.perf_counter()
        rec, _ = twin.run_lockstep(m)
        ref = twin.reference(m)
        yield Replay(m, rec, ref, time.perf_counter() - t0)


def replay_summary(camp: Campaign, count: int) -> dict[str, Any]:
    """The replays' figures: each run's reference deviations and wall time, and per signal
    the deviation's floor (the RMS of what does not repeat) over them."""
    runs, diffs = [], []
    for r in replay_runs(camp, count):
        runs.append({"index": r.index, "reference_rms": reference_deviation(r.record,
                                                                              r.reference),
                     "wall_s": r.wall_s})
        diffs.append({k: np.asarray(v) for k, v in
                      reference_differences(r.record, r.reference).items()})
    return {"runs": runs, "deviation_floor": deviation_floor(diffs) if len(diffs) >= 2 else {}}
