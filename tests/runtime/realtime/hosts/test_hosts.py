"""Across hosts and clocks: sites that share no network stack and no wall clock.

Each site and the broker runs in a network namespace of its own on a bridge (bed.py), TLS
and per-site credentials from `idhil secure init`, the UDP data plane between the site
namespaces, and each site process on its own wall clock by libfaketime: the vehicle's on
time, the engine's 180 ms fast and 40 ppm fast, the battery's 250 ms slow and 30 ppm slow.
CLOCK_MONOTONIC stays true and shared, which is how the truth is measured: each site stamps
step 0 on both clocks.

Stated bounds, and why:
- start: every site's step-0 deadline (the agreed instant mapped through its offset
  estimate) within 1 ms of the others on the true clock (the issue's bound; the estimate
  errs by at most half its round trip through the broker, about 0.5-1 ms here). When step
  0 actually began adds the step clock's own lateness, which this 2-core machine's load
  makes a few ms now and then on one clock too: reported by bench/hosts.py, not asserted.
- offsets: each estimate within its own stated bound (half the kept round trip) of the
  truth at step 0, plus what the clock drifted between the estimate and step 0 (under
  2 s at 40 ppm: 0.08 ms; allowed 0.15 ms).
- ages: each link's age quantiles (10, 50, 90 %) and mean within one step of the same run
  on one clock (all sites on true time, same bed, same seed).
- E: the one-host agreement bounds of test_realtime.py (agreement.py), for run 0.
- one-way delays: recorded corrected for the offsets (a 250 ms clock offset would show as
  250 ms of delay): their median within 5 ms of the emulated draws, as on one host.
"""

from __future__ import annotations

import json
import shutil
import signal
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from idhil.runtime.campaign.campaign import Campaign
from idhil.runtime.config import schema as config
from idhil.runtime.config.names import SITES
from idhil.runtime.records.mcap import read_messages
from idhil.runtime.records.run_record import load_npz
from tests.runtime.realtime.agreement import agreement
from tests.runtime.realtime.hosts.bed import HostBed, namespaces, unavailable
from tests.runtime.realtime.hosts.bed_campaign import (
    CLOCKS,
    ONE_CLOCK,
    BedCampaign,
    realtime_json,
    run_wall_minus_monotonic_ns,
    step0,
    true_offsets_ms,
)

WHY = unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(WHY is not None, reason=WHY or "")]

RUNS = 2  # --iterations 1
# 30 s: long enough that the network's effect on the battery energy dwarfs what a shift of
# the engine's start by a step or two does to it (17 kW for 20 ms: 340 J a step; the 12-s
# window of the one-host test has a bound of 515 J, too close on 2 cores and a TLS broker)
WINDOW = "0:30"
LINKS = ("P_batt_des", "P_eng_dmd", "P_gen", "P_batt")


@pytest.fixture(scope="module")
def folders():
    made: list[Path] = []

    def make() -> Path:
        made.append(Path(tempfile.mkdtemp(prefix="idhil-bed-")))
        return made[-1]

    yield make
    for f in made:
        shutil.rmtree(f, ignore_errors=True)


def _campaign(folder: Path, clocks, args: list[str]) -> tuple[Path, dict]:
    with HostBed() as bed:
        result = BedCampaign(bed, folder, clocks, data_plane="mqtt").run_all(args)
    return Path(result["out"]), result


@pytest.fixture(scope="module")
def skewed(folders):
    """Samples through the broker's namespace, as the one-host agreement test sends them."""
    return _campaign(folders(), CLOCKS, ["--window", WINDOW, "--iterations", str(RUNS - 1)])


@pytest.fixture(scope="module")
def one_clock(folders):
    root, _ = _campaign(folders(), ONE_CLOCK, ["--window", WINDOW, "--iterations", "0"])
    return root


@pytest.fixture(scope="module")
def link_down(folders):
    """Peer to peer over UDP between the site namespaces; run 1 loses the battery's cable
    for 3 s. (root, the --json result)."""
    folder = folders()
    with HostBed() as bed:
        camp = BedCampaign(bed, folder, CLOCKS, cycler=True)
        camp.start()
        coord = camp.coordinator(["--window", "0:8", "--iterations", "2"])
        mcap = camp.out / camp.name / "iter-001" / "battery.mcap"  # made when run 1 starts
        end = time.monotonic() + 120
        while not mcap.exists():
            assert time.monotonic() < end and coord.poll() is None, camp.logs()
            time.sleep(0.05)
        time.sleep(1.5 + 1.0)  # the start margin (realtime.start_delay_s), then 1 s in
        # (the file is opened once the start instant is known: the run is 1-2.5 s in)
        bed.link("battery", up=False)  # the battery lab's cable pulled
        time.sleep(3.0)
        bed.link("battery", up=True)
        stdout, stderr = coord.communicate(timeout=180)
        assert coord.returncode == 0, stderr[-3000:] + camp.logs()
    return camp.out / camp.name, json.loads(stdout), camp.cycler_log


def test_the_campaign_learns_across_the_namespaces_on_differing_clocks(skewed):
    _, result = skewed
    its = result["iterations"]
    assert len(its) == RUNS and not any(i["aborted"] for i in its)
    assert its[1]["E_ratio"] < 0.8 * its[0]["E_ratio"]  # as on one host (test_realtime.py)


def test_the_site_clocks_differ_as_the_bed_set_them(skewed):
    root, _ = skewed
    first, last = realtime_json(root, 0), realtime_json(root, RUNS - 1)
    t0 = true_offsets_ms(first, run_wall_minus_monotonic_ns(first))
    t1 = true_offsets_ms(last, run_wall_minus_monotonic_ns(last))
    span_s = (step0(last)["vehicle"][0] - step0(first)["vehicle"][0]) / 1e9
    for site, clock in CLOCKS.items():
        assert abs(t0[site] - clock.offset_ms) < 5.0, (site, t0[site])  # plus drift since
        drift_ppm = (t1[site] - t0[site]) / 1e3 / span_s * 1e6
        # 3 ppm: 0.1 ms over the ~40 s between the two stamps (each pairs its clocks to
        # well under a microsecond, wall_clock._wall_minus_monotonic_ns)
        assert abs(drift_ppm - clock.drift_ppm) < 3.0, (site, drift_ppm)


def test_sites_start_step_0_within_1_ms_of_each_other_on_the_true_clock(skewed):
    root, _ = skewed
    for m in range(RUNS):
        deadlines = [meta["clock"]["step0_deadline_monotonic_ns"]
                     for meta in realtime_json(root, m)["sites"].values()]
        assert len(deadlines) == 3
        assert (max(deadlines) - min(deadlines)) / 1e6 < 1.0, (m, deadlines)


def test_each_offset_estimate_is_within_its_stated_bound_of_the_true_offset(skewed):
    root, _ = skewed
    for m in range(RUNS):
        rt = realtime_json(root, m)
        truth = true_offsets_ms(rt, run_wall_minus_monotonic_ns(rt))
        for site in SITES:
            est = rt["clock_offsets"][site]
            error = abs(est["offset_ms"] - truth[site])
            assert error <= est["rtt_ms"] / 2 + 0.15, (m, site, error, est)


def test_offsets_are_re_estimated_during_a_run_and_the_drift_reported(skewed):
    root, _ = skewed
    sync = realtime_json(root, 0)["clock_sync"]
    for site in SITES:
        # before, every 10 s (RESYNC_S) of a 30-s window and its 1.5-s start margin, after
        assert len(sync[site]["estimates"]) >= 4, sync[site]
        assert np.isfinite(sync[site]["drift_ppm"])


@pytest.mark.parametrize("plane", ["mqtt", "udp"])
def test_recorded_one_way_delays_are_corrected_for_the_clock_offsets_and_say_so(
        plane, request):
    root, *_ = request.getfixturevalue("skewed" if plane == "mqtt" else "link_down")
    cfg = config.load(root / "campaign.toml")
    schedules = Campaign.in_memory(cfg).case.schedules(0)
    coupling, _ = load_npz(root / "iter-000" / "coupling.npz")
    bounds = realtime_json(root, 0)["one_way_delays"]
    for link in LINKS:
        measured = coupling[link]["delay_ms"]
        emulated = schedules[link].delay_ms
        ok = np.isfinite(measured) & np.isfinite(emulated)
        assert ok.mean() > 0.9, link
        assert abs(np.median(measured[ok] - emulated[ok])) < 5.0, link
        assert "offset" in bounds[link]["corrected"]
        assert 0 < bounds[link]["error_bound_ms"] < 5.0, bounds[link]


def test_step_tags_and_ages_are_those_of_the_same_run_on_one_clock(skewed, one_clock):
    root, _ = skewed
    skew, _ = load_npz(root / "iter-000" / "coupling.npz")
    one, _ = load_npz(one_clock / "iter-000" / "coupling.npz")
    for link in LINKS:
        a, b = skew[link]["age"], one[link]["age"]
        qa, qb = np.percentile(a, (10, 50, 90)), np.percentile(b, (10, 50, 90))
        assert np.all(np.abs(qa - qb) <= 1.0), (link, qa, qb)
        assert abs(a.mean() - b.mean()) <= 1.0, (link, a.mean(), b.mean())


def test_the_run_agrees_with_lockstep_within_the_one_host_bounds(skewed):
    root, _ = skewed
    got = agreement(root)
    assert got.within_bounds(), got.as_dict()


def test_a_namespace_whose_link_goes_down_mid_run_trips_safely_and_the_next_run_arms(
        link_down):
    root, result, cycler_log = link_down
    its = result["iterations"]
    assert [i["aborted"] for i in its] == [False, True, False], its
    assert "battery" in its[1]["reason"], its[1]["reason"]
    battery = [msg | {"t_ns": t} for _, t, msg in read_messages(
        root / "iter-001" / "battery.mcap", {"/battery/events"})]  # t: the site's clock
    kinds = [e["kind"] for e in battery]
    assert "safe_state" in kinds and ("trip" in kinds or "abort" in kinds), battery
    # The cycler's output went off within 0.5 s of the trip: the stand-in logs on true
    # time, the site on its own clock (250 ms slow).
    rt = realtime_json(root, 1)
    offset_ns = true_offsets_ms(rt, run_wall_minus_monotonic_ns(rt))["battery"] * 1e6
    trips = [e["t_ns"] for e in battery if e["kind"] == "trip"] or [
        e["t_ns"] for e in battery if e["kind"] == "abort"]
    detected = min(trips) - offset_ns
    rows = [json.loads(x) for x in cycler_log.read_text().splitlines()]
    off = [r["t_s"] * 1e9 - detected for r in rows
           if r["name"] == "output" and r["value"] == 0.0 and r["t_s"] * 1e9 >= detected - 1e6]
    assert off and off[0] <= 0.5e9, (off[:3], battery)
    for site in ("vehicle", "engine"):  # the others ended the run too, and said why
        events = [msg for _, _, msg in read_messages(root / "iter-001" / f"{site}.mcap",
                                                     {f"/{site}/events"})]
        assert any(e["kind"] == "abort" for e in events), (site, its[1]["reason"], events)


def test_the_bed_leaves_nothing_behind_also_after_a_failure():
    with pytest.raises(RuntimeError, match="mid-build"), HostBed() as bed:
        proc = bed.spawn("engine", ["sleep", "600"])
        prefix = bed.prefix
        raise RuntimeError("mid-build failure")
    assert proc.poll() == -signal.SIGTERM
    assert not [ns for ns in namespaces() if ns.startswith(prefix + "-")]
