"""Sweeps on a real local Dask cluster (a scheduler and worker processes): each campaign's
figures equal the same campaign run alone, a failing case stops no other, and a sweep whose
client and a worker are killed resumes and loses nothing."""

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from idhil.runtime.campaign.campaign import Campaign
from idhil.runtime.config import schema as config_mod
from idhil.runtime.records.run_record import load_npz
from idhil.runtime.sweep import spec as spec_mod
from idhil.runtime.sweep.runner import run_sweep

pytestmark = pytest.mark.slow

IDHIL = [sys.executable, "-m", "idhil.runtime.cli"]
FIGURES = ("E", "E_ratio", "E_ratio_internet", "floor_ratio", "reference_rms")

SWEEP = """
iterations = 2
replays = 2
[set]
"run.window_s" = [0.0, 6.0]
[grid]
"run.seed" = [1, 2]
[[case]]
"run.cycle" = "{missing}"
"""


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    f = root / "s.toml"
    f.write_text(SWEEP.format(missing=root / "no-such-cycle.csv"))
    spec = spec_mod.load(f)
    with open(os.devnull, "w") as quiet:
        result = run_sweep(spec, root / "out", f, workers=2, stream=quiet)
    return root, spec, result


def alone(toml: Path, out: Path, iterations: int) -> Campaign:
    """The campaign as `idhil campaign toml` makes it."""
    camp = Campaign.create(config_mod.load(toml), out)
    camp.run(iterations)
    camp.writer.flush()
    return camp


def test_each_campaign_of_a_sweep_equals_its_campaign_toml_run_alone(swept, tmp_path):
    _, spec, result = swept
    for c in result["campaigns"][:2]:
        folder = Path(c["folder"])
        camp = alone(folder / "campaign.toml", tmp_path / folder.name, spec.iterations)
        swept_summaries = json.loads((folder / "case.json").read_text())["summaries"]
        assert len(swept_summaries) == len(camp.summaries) == spec.iterations + 1
        for a, b in zip(swept_summaries, camp.summaries):
            assert {k: a[k] for k in FIGURES} == {k: b.to_dict()[k] for k in FIGURES}
        last = f"iter-{spec.iterations:03d}/coupling.npz"
        mine, theirs = load_npz(folder / last)[0], load_npz(tmp_path / folder.name / last)[0]
        for sig in mine:
            for arr in ("sender", "receiver", "correction"):
                assert np.array_equal(mine[sig][arr], theirs[sig][arr], equal_nan=True)


def test_a_failing_case_is_recorded_with_its_reason_and_the_others_complete(swept):
    _, _, result = swept
    statuses = [c["status"] for c in result["campaigns"]]
    assert statuses == ["ok", "ok", "failed"]
    bad = result["campaigns"][2]
    assert "no-such-cycle.csv" in bad["error"] and "\n" not in bad["error"]
    assert result["workers"] == 2
    assert all(len(c["iterations"]) == 3 for c in result["campaigns"][:2])


def test_the_table_has_a_row_per_campaign_and_run_with_the_axis_values(swept):
    root, _, result = swept
    table = pq.read_table(result["table"]).to_pylist()
    kinds = [(r["case"], r["kind"], r["iteration"]) for r in table]
    assert kinds == [(c, k, m) for c in (0, 1) for k, m in
                     [("iteration", 0), ("iteration", 1), ("iteration", 2),
                      ("replay", 3), ("replay", 4)]] + [(2, "iteration", None)]
    assert [r["run.seed"] for r in table[:5]] == [1] * 5
    assert table[-1]["status"] == "failed" and table[-1]["error"]
    assert all(r["worker"].startswith("tcp://127.0.0.1:") for r in table[:10])
    first = json.loads((root / "out" / "case-000" / "case.json").read_text())
    assert table[2]["E_ratio"] == first["summaries"][2]["E_ratio"]
    assert (root / "out" / "summary.html").is_file()


def descendants(pid: int) -> list[int]:
    """Every process below pid (from /proc)."""
    children: dict[int, list[int]] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                ppid = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(p.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def wait_for(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.1)


@pytest.mark.timeout(600)  # three clusters start in it: slow on a machine shared many ways
def test_a_sweep_resumes_after_its_client_and_a_worker_are_killed(tmp_path):
    f = tmp_path / "k.toml"
    f.write_text('iterations = 2\n[set]\n"run.window_s" = [0.0, 4.0]\n'
                 '[grid]\n"run.seed" = [3, 4, 5]\n')
    out = tmp_path / "out"
    cmd = [*IDHIL, "sweep", str(f), "--out", str(out), "--workers", "2"]
    client = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True)
    cases = [out / f"case-{i:03d}" for i in range(3)]
    try:
        def mid_way() -> bool:  # a campaign with a complete iteration and more to go
            for c in cases:
                try:
                    n = json.loads((c / "state.json").read_text())["next_iteration"]
                except (OSError, ValueError, KeyError):
                    continue
                if 1 <= n < 3 and not (c / "case.json").exists():
                    return True
            return False

        wait_for(mid_way, 240, "a campaign mid-way")
        # The workers are the client's children that multiprocessing spawned (its nannies
        # run in the client's process); its resource tracker is not one.
        workers = [p for p in descendants(client.pid) if b"spawn_main" in
                   Path(f"/proc/{p}/cmdline").read_bytes()]
        assert len(workers) == 2, "not two worker processes"
        os.kill(workers[0], signal.SIGKILL)
        wait_for(lambda: any((c / "case.json").exists() for c in cases), 240, "a case done")
        below = descendants(client.pid)
        client.send_signal(signal.SIGKILL)
        client.wait(30)
        # The cluster goes with its client: no worker is left writing into the folders.
        wait_for(lambda: not any(Path(f"/proc/{p}").exists() for p in below), 60,
                 "the cluster's processes to end")
    finally:
        if client.poll() is None:
            client.kill()
    done_before = {c.name: (c / "case.json").read_text() for c in cases
                   if (c / "case.json").exists()}
    assert 1 <= len(done_before) < 3
    again = subprocess.run([*cmd, "--json"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    result = json.loads(again.stdout)
    assert [c["status"] for c in result["campaigns"]] == ["ok"] * 3
    assert f"{len(done_before)} complete" in again.stderr
    for name, text in done_before.items():  # a complete case is not run again
        assert (out / name / "case.json").read_text() == text
    spec = spec_mod.load(f)
    for c, case in zip(result["campaigns"], spec.cases):
        cfg = config_mod.parse(tomllib.loads(config_mod.dumps(case.cfg)))
        camp = Campaign.in_memory(cfg)
        camp.run(spec.iterations)
        assert [s["E"] for s in c["iterations"]] == [s.E for s in camp.summaries]
        assert [s["reference_rms"] for s in c["iterations"]] == \
            [s.reference_rms for s in camp.summaries]
