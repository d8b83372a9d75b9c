"""Which runs may be learned from: the declared abort and degraded rules."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from idhil.runtime.clocks import lockstep
from idhil.runtime.config import schema as config
from idhil.runtime.links.schedule import resolve
from idhil.runtime.records.verdict import VerdictRules, verdict
from idhil.runtime.sites import case_study

RULES = VerdictRules(abort_stale_steps=200, degraded_loss=0.1)


@pytest.fixture(scope="module")
def case():
    cfg = config.default()
    return case_study.build(replace(cfg, run=replace(cfg.run, window_s=(0.0, 20.0))))


def run_with(case, link: str, delay_ms: np.ndarray, lost: np.ndarray):
    sc = case.schedules(0)
    sc[link] = resolve(delay_ms, lost, case.cfg.run.dt_s)
    return lockstep.run(case.sites, case.links, sc)


def test_a_clean_run_may_be_learned_from(case):
    n = case.steps
    rec = run_with(case, "P_batt_des", np.full(n, 70.0), np.zeros(n, bool))
    assert verdict(rec, RULES) == ""


def test_a_link_that_delivers_nothing_aborts_the_run(case):
    n = case.steps
    rec = run_with(case, "P_batt_des", np.full(n, 70.0), np.ones(n, bool))
    assert verdict(rec, RULES) == "link P_batt_des: nothing arrived at t=2.00 s"


def test_a_link_that_stops_for_longer_than_the_limit_aborts_the_run(case):
    n = case.steps
    lost = np.zeros(n, bool)
    lost[500:800] = True
    rec = run_with(case, "P_gen", np.full(n, 1.0), lost)
    assert verdict(rec, RULES).startswith("link P_gen: stale for 201 steps")


def test_a_lossy_run_is_degraded_unless_the_config_says_learn_from_it(case):
    n = case.steps
    lost = np.random.default_rng(0).random(n) < 0.2
    rec = run_with(case, "P_batt_des", np.full(n, 70.0), lost)
    assert verdict(rec, RULES).startswith("degraded: link P_batt_des lost 2")
    assert verdict(rec, replace(RULES, learn_from_degraded=True)) == ""


def test_missed_steps_degrade_a_run_and_a_sites_own_abort_comes_first(case):
    n = case.steps
    rec = run_with(case, "P_batt_des", np.full(n, 70.0), np.zeros(n, bool))
    assert verdict(rec, RULES, missed={"engine": 3}) == "degraded: missed steps engine 3"
    assert verdict(rec, RULES, "site battery aborted: trip", {"engine": 3}) == (
        "site battery aborted: trip")


def test_a_stalled_site_degrades_the_run_and_is_learned_from_only_if_allowed(case):
    n = case.steps
    rec = run_with(case, "P_batt_des", np.full(n, 70.0), np.zeros(n, bool))
    rules = replace(RULES, degraded_late_s=0.1)
    late = {"vehicle": 0.002, "engine": 0.31, "battery": 0.0}
    assert verdict(rec, rules, late=late) == (
        "degraded: a step began late (stall) at engine 310 ms (realtime.degraded_late_s 0.1 s)")
    assert verdict(rec, replace(rules, learn_from_degraded=True), late=late) == ""
    assert verdict(rec, rules, late={"vehicle": 0.002, "engine": 0.09}) == ""  # jitter
