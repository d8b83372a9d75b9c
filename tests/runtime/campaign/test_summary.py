"""An iteration's summary: the `--json` contract pinned in one type, and the summary.json /
state.json form that a campaign folder written before the type existed still reads back in."""

from __future__ import annotations

import json

from idhil.runtime.campaign.summary import IterationSummary, SignalError

JSON_KEYS = {"index", "E", "E_ratio", "E_ratio_internet", "floor_ratio", "signals",
             "reference_rms", "aborted"}

# One iteration as state.json held it before IterationSummary (a real-time run's, with what
# its run record added).
OLD = {
    "index": 1, "aborted": False, "reason": "", "E": 1.2, "E_ratio": 0.6,
    "E_ratio_internet": 0.5, "floor_ratio": 0.3,
    "signals": {"P_gen": {"norm": 3.0, "rms": 2.0}}, "reference_rms": {"P_batt": 40.0},
    "wall_s": 2.5, "simulated_s": 20.0, "links": {"P_gen": {"lost": 0}}, "excluded": [],
    "realtime": True, "missed_steps": 0, "rig": {"ideal": False, "run_index": 1},
    "convergence": {"P_gen": {"monotonic": True, "worst": 0.5, "message": ""}},
    "guard_events": ["P_gen: rolled back"],
}


def test_a_summary_written_before_the_type_existed_reads_back_unchanged():
    s = IterationSummary.from_dict(json.loads(json.dumps(OLD)))
    assert s.signals["P_gen"] == SignalError(3.0, 2.0)
    assert s.extra == {"realtime": True, "missed_steps": 0}
    assert s.to_dict() == OLD
    assert IterationSummary.from_dict(s.to_dict()) == s


def test_the_json_contract_of_an_iteration_is_its_public_keys_and_an_aborted_runs_reason():
    s = IterationSummary.from_dict(OLD)
    assert set(s.to_json()) == JSON_KEYS
    assert s.to_json()["E_ratio_internet"] == 0.5 and s.to_json()["floor_ratio"] == 0.3
    aborted = IterationSummary.from_dict({**OLD, "aborted": True, "reason": "link P_gen: stale",
                                          "E": None, "E_ratio": None})
    assert aborted.to_json()["reason"] == "link P_gen: stale"
    assert set(aborted.to_json()) == JSON_KEYS | {"reason"}

