"""Which runs may be learned from: the declared abort and degraded rules; the verdict appended
to a site's closed MCAP file, read back with the mcap reader."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from mcap.reader import make_reader

from idhil.runtime.clocks import lockstep
from idhil.runtime.config import schema as config
from idhil.runtime.links.schedule import resolve
from idhil.runtime.records.mcap import (
    LOG_LEVELS,
    McapRecorder,
    coupling_sent_channel,
    events_channel,
    read_messages,
)
from idhil.runtime.records.verdict import VerdictRules, record_verdict, verdict
from idhil.runtime.sites import case_study
from tests.runtime.records.schema_check import invalid_messages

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


def _site_file(path, killed: bool = False):
    """An MCAP file as a site leaves it: channels, steps, an event, its metadata and the
    config attached; `killed`: cut in its last chunk, without summary or footer."""
    ch = coupling_sent_channel("engine", "P_gen")
    with McapRecorder(path, metadata={"site": "engine"}, events=events_channel("engine"),
                      source="engine", flush_interval_s=10.0, max_chunk_bytes=4096,
                      attachments={"campaign.toml": ("application/toml", b"[run]\n")}) as rec:
        cid = rec.add_channel(ch)
        for k in range(400):
            rec.write(cid, 1_000 + k, {"k": k, "t": k * 0.01, "sender": 1e3 * k, "seq": k})
        rec.event(2_000, "clamp", "T_cmd at its limit", k=399)
    if killed:
        path.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])


def _mcap(path):
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(c.topic, m.log_time, json.loads(m.data))
                    for _, c, m in reader.iter_messages(log_time_order=False)]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    return summary, messages, metadata, attachments


def test_a_verdict_decided_after_the_site_closed_its_file_ends_the_file(tmp_path):
    path = tmp_path / "engine.mcap"
    _site_file(path)
    _, before, _, _ = _mcap(path)
    reason = "link P_gen: stale for 201 steps at t=2.01 s"
    record_verdict(path, "engine", 3, reason)
    summary, after, metadata, attachments = _mcap(path)
    assert summary is not None and summary.statistics.message_count == len(before) + 1
    assert after[:-1] == before  # nothing the site recorded changed
    topic, _, log = after[-1]
    assert topic == "/engine/events" and log["level"] == LOG_LEVELS["ERROR"]
    assert log["message"] == (f"aborted: run 3 not learned from: {reason} (the coordinator's "
                              "verdict)")
    assert log["name"] == "engine" and log["verdict"] == "aborted"
    assert metadata["idhil.verdict"]["reason"] == reason
    assert metadata["idhil.verdict"]["learned_from"] == "false"
    assert metadata["idhil"] == {"site": "engine"}
    assert attachments == {"campaign.toml": b"[run]\n"}
    assert list(invalid_messages(path)) == []  # the event passes the foxglove.Log schema


def test_a_killed_sites_file_gets_the_verdict_after_its_last_whole_chunk(tmp_path):
    path = tmp_path / "engine.mcap"
    _site_file(path, killed=True)
    kept = [m for _, _, m in read_messages(path)]
    assert 0 < len(kept) < 401
    record_verdict(path, "engine", 1, "")
    summary, after, metadata, _ = _mcap(path)
    assert summary is not None and [m for _, _, m in after[:-1]] == kept
    assert after[-1][2]["level"] == LOG_LEVELS["INFO"] and after[-1][2]["kind"] == "complete"
    assert metadata["idhil.verdict"]["outcome"] == "complete"


def test_a_degraded_run_is_a_warning_and_an_unreadable_file_is_left_as_it_was(tmp_path):
    path = tmp_path / "engine.mcap"
    _site_file(path)
    record_verdict(path, "engine", 2, "degraded: link P_batt_des lost 21% of its samples")
    _, after, _, _ = _mcap(path)
    assert after[-1][2]["level"] == LOG_LEVELS["WARNING"]
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    record_verdict(junk, "engine", 2, "")
    assert junk.read_bytes() == b"not an mcap file at all"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["engine.mcap", "junk.mcap"]


def test_a_run_whose_sites_refused_forged_samples_is_not_learned_from():
    from idhil.runtime.records.verdict import forgery_reason

    assert forgery_reason({"engine": {"range": 2, "reordered": 5}, "vehicle": {}}) == ""
    why = forgery_reason({"engine": {"conflict": 3, "range": 1}, "battery": {"step_window": 1}})
    assert why == ("samples no genuine sender makes were refused (battery 1 step_window; "
                   "engine 3 conflict): not learned from")
