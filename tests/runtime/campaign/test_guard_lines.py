"""The guard's decisions of an iteration are said in one line (stderr and report)."""

import io

import numpy as np

from idhil.ilc.law import RunData
from idhil.ilc.learner import Guard, Learner
from idhil.ilc.ql_law import p_law
from idhil.runtime.campaign.campaign import Progress
from idhil.runtime.campaign.guard_lines import fold
from idhil.runtime.campaign.live_table import LiveTable

SIGNALS = ("P_batt_des", "P_eng_dmd", "P_gen", "P_batt")


def run_with_error(e: np.ndarray) -> RunData:
    return RunData(e, np.zeros(e.size), np.ones(e.size, dtype=int), np.zeros(e.size))


def decisions(system_e: float) -> list[str]:
    """What four learners' guards say when one system error exceeds their best."""
    out = []
    for s in SIGNALS:
        lr = Learner(s, p_law(1.0), Guard(margin=0.02, gain_factor=0.5))
        st = lr.learn(lr.start(3), run_with_error(np.ones(3)), 1.0, "iteration 0")
        out += lr.learn(st, run_with_error(np.ones(3)), system_e, "iteration 1").events
    return out


def test_one_reason_for_four_signals_is_one_line_naming_them_all():
    events = decisions(1.5)
    assert len(events) == 4
    (line,) = fold(events)
    assert line.startswith("E 1.5 exceeds best 1 by more than 2%: ")
    assert all(s in line for s in SIGNALS) and line.endswith("gain x0.5")


def test_other_reasons_and_lines_of_another_shape_are_kept():
    events = [*decisions(1.5), "P_gen iteration 1: something else entirely"]
    assert fold(events)[1:] == ["P_gen iteration 1: something else entirely"]
    assert fold([]) == []


def test_the_live_table_prints_one_guard_line_per_iteration():
    out = io.StringIO()
    table = LiveTable(SIGNALS, out)
    summary = {"index": 1, "aborted": False, "E_ratio": 0.9, "wall_s": 0.5,
               "signals": {s: {"rms": 1e3} for s in SIGNALS},
               "reference_rms": {"P_batt": 2e3}, "guard_events": decisions(1.5)}
    table(Progress(summary, 3))
    guard = [x for x in out.getvalue().splitlines() if x.startswith("  guard: ")]
    assert len(guard) == 1 and all(s in guard[0] for s in SIGNALS)
