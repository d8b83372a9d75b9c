"""One case on a worker, outside any cluster: it runs, resumes from its state, and fails
alone with a one-line reason."""

import json
import tomllib

from idhil.runtime.campaign.campaign import Campaign
from idhil.runtime.config import schema as config_mod
from idhil.runtime.sweep import spec as spec_mod
from idhil.runtime.sweep.task import CaseTask, completed, open_campaign, run_case


def case(tmp_path, text='[set]\n"run.window_s" = [0.0, 2.0]\n', iterations=2):
    spec = spec_mod.parse(tomllib.loads(f"iterations = {iterations}\n{text}"))
    c = spec.cases[0]
    return CaseTask(c.index, c.values, c.cfg, str(tmp_path / c.folder), iterations,
                    report=False)


def test_a_case_interrupted_mid_way_resumes_from_its_state_with_the_same_figures(tmp_path):
    task = case(tmp_path)
    camp = open_campaign(task.cfg, tmp_path / "case-000")
    camp.run(1)  # two of its three runs, then "killed"
    camp.writer.flush()
    assert completed(tmp_path / "case-000") is None
    out = run_case(task)
    assert out["status"] == "ok" and out["worker"] == ""
    alone = Campaign.in_memory(config_mod.parse(tomllib.loads(config_mod.dumps(task.cfg))))
    alone.run(2)
    assert [s["E"] for s in out["summaries"]] == [s.E for s in alone.summaries]
    assert [s["reference_rms"] for s in out["summaries"]] == \
        [s.reference_rms for s in alone.summaries]
    assert completed(tmp_path / "case-000")["summaries"] == out["summaries"]
    assert run_case(task) == json.loads((tmp_path / "case-000" / "case.json").read_text())


def test_a_start_killed_before_its_first_state_starts_afresh(tmp_path):
    task = case(tmp_path, iterations=0)
    folder = tmp_path / "case-000"
    folder.mkdir()
    (folder / "campaign.toml").write_text("half written")
    out = run_case(task)
    assert out["status"] == "ok" and len(out["iterations"]) == 1


def test_a_case_that_fails_when_it_runs_returns_its_reason_in_one_line(tmp_path):
    task = case(tmp_path, f'[set]\n"run.cycle" = "{tmp_path / "none.csv"}"\n')
    out = run_case(task)
    assert out["status"] == "failed" and "none.csv" in out["error"]
    assert "\n" not in out["error"] and out["iterations"] == []
    assert completed(tmp_path / "case-000") is None
