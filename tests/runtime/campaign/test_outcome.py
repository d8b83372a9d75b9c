"""A campaign's closing lines and the report's opening: each signal's and physical output's
deviation from the zero-delay run, last run against the uncompensated one, and E/E0 beside
its floor."""

from dataclasses import replace

import pytest

from idhil.runtime.campaign import outcome
from idhil.runtime.campaign.campaign import Campaign
from idhil.runtime.commands import run_campaign
from idhil.runtime.config import schema as config

pytestmark = pytest.mark.slow  # lockstep campaigns of a 20-s window: a few seconds in all

KEYS = ("P_eng_dmd", "P_batt_des", "P_gen", "P_batt", "v_kph", "SOC_pct", "fuel_g")


@pytest.fixture(scope="module")
def short():
    cfg = config.with_overrides(config.default(), window=[0.0, 20.0])
    camp = Campaign.in_memory(cfg)
    camp.run(1)
    return cfg, camp, outcome.uncompensated(camp)


def test_the_yardstick_is_run_0_with_holding_receivers_and_nothing_learned(short):
    cfg, _, base = short
    bare = Campaign.in_memory(replace(cfg, ilc=replace(cfg.ilc, predictor="none")))
    bare.run(0)  # bench/fidelity.py's uncompensated run, made as a campaign makes run 0
    assert base == bare.summaries[0]["reference_rms"]
    assert set(KEYS) <= set(base) and all(base[k] > 0 for k in KEYS)


def test_the_closing_lines_name_every_signal_and_output_and_the_floor(short):
    _, camp, base = short
    result = camp.result()
    lines = outcome.closing_lines(base, result)
    assert lines[0].startswith("deviation from the zero-delay run after 1 iterations")
    named = [line.split()[0] for line in lines[1:8]]
    assert named == ["P_eng_dmd", "P_batt_des", "P_gen", "P_batt", "speed", "SOC", "fuel"]
    last = result["iterations"][-1]["reference_rms"]
    assert f"{1 - last['P_batt'] / base['P_batt']:.0%}".lstrip("-") in lines[4]
    assert lines[-1].startswith(f"E/E0 {result['iterations'][-1]['E_ratio']:.3f} beside its "
                                f"floor {result['floor_ratio']:.3f}")


def test_an_aborted_last_run_is_passed_over_for_the_last_complete_one(short):
    _, camp, base = short
    its = camp.result()["iterations"]
    aborted = [its[0], {**its[1], "aborted": True}]
    (row,) = [r for r in outcome.rows(base, aborted) if r.name == "P_batt"]
    assert row.last == pytest.approx(its[0]["reference_rms"]["P_batt"] / 1e3)


def test_a_campaign_ends_with_them_and_its_report_opens_with_them(tmp_path, capsys):
    cfg = config.with_overrides(config.default(), window=[0.0, 20.0])
    camp = Campaign.create(cfg, tmp_path / "c")
    assert run_campaign(camp, 1, False) == 0
    err = capsys.readouterr().err.splitlines()
    start = next(i for i, x in enumerate(err) if x.startswith("deviation from the zero-delay"))
    assert err[start + 7].lstrip().startswith("fuel") and err[start + 9].startswith("E/E0 ")
    assert err[-2].startswith("report: ") and err[-1].startswith(f"records: {camp.root} (")
    html = (camp.root / "report.html").read_text()
    opening = html[html.index("</h1>"):html.index("reduction of E")]
    assert "uncompensated" in opening and "beside its floor" in opening
    assert all(f"<td style='text-align:left'>{n}</td>" in opening for n in ("P_batt", "speed"))
