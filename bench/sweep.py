"""Sweep benchmark: what running campaigns on the Dask engine costs and gains (issue 22).

Measured in one run, each through the command line as a user runs it:

- overhead: a sweep of one campaign (`idhil sweep --workers 1`) against the same campaign
  by `idhil campaign` (goal <= 1.05x): the default one, the whole cycle and 15 iterations,
  the better of two tries each, alternated (--quick: 1 iteration);
- scaling: the campaigns per hour of a sweep of SCALING_CASES short campaigns on 2 workers
  against 1 worker (goal >= 1.8x on this 2-core machine);
- identical: every campaign's figures (E and every reference deviation, per run) in the
  2-worker sweep equal those of the 1-worker sweep and of the campaign run alone;
- resilience: a sweep of many short campaigns whose client is SIGKILLed mid-way, after one
  of its workers was, resumed into its folder: every case complete, every run in the table,
  each case's figures those of the campaign run alone.

The machine's load (1-min load average, at the start and end of each part) goes into the
JSON and the table: the figures hold only for the load they were measured under.

- hosts (--hosts, root): the cluster path, a `dask scheduler` and two `dask worker`s each in
  a network namespace of its own (the multi-host bed of tests/runtime/realtime/hosts), the
  sweep's client in another, `--scheduler` at the scheduler's address.

    python bench/sweep.py [--json] [--resilience-cases N] [--hosts] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from figures import publish

IDHIL = [sys.executable, "-m", "idhil.runtime.cli"]
OVERHEAD_ITERATIONS = 15  # the default campaign: the whole shipped cycle, as `idhil demo`
SCALING_CASES = 20
SCALING_WINDOW = (0.0, 20.0)  # [s] short campaigns
SCALING_ITERATIONS = 2
RESILIENCE_CASES = 200
RESILIENCE_WINDOW = (0.0, 4.0)
RESILIENCE_ITERATIONS = 1


def load() -> float:
    return os.getloadavg()[0]


def timed(cmd: list[str]) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        sys.exit(f"sweep bench: {' '.join(cmd[3:])} failed: {done.stderr.strip()[-500:]}")
    return wall, done


def sweep_file(path: Path, window: tuple[float, float] | None, iterations: int,
               seeds: list[int] | None) -> Path:
    lines = [f"iterations = {iterations}"]
    if window:
        lines += ["[set]", f'"run.window_s" = {list(window)}']
    if seeds:
        lines += ["[grid]", f'"run.seed" = {seeds}']
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def overhead(tmp: Path, iterations: int = OVERHEAD_ITERATIONS) -> dict[str, Any]:
    """The default campaign by `idhil campaign` and as a 1-campaign sweep, each twice,
    alternated."""
    f = sweep_file(tmp / "one.toml", None, iterations, None)
    campaign, sweep = [], []
    before = load()
    for n in range(2):
        wall, _ = timed([*IDHIL, "campaign", "--iterations", str(iterations),
                         "--out", str(tmp / f"camp-{n}")])
        campaign.append(wall)
        wall, _ = timed([*IDHIL, "sweep", str(f), "--workers", "1", "--out",
                         str(tmp / f"one-{n}")])
        sweep.append(wall)
    return {"campaign_s": campaign, "sweep_s": sweep, "ratio": min(sweep) / min(campaign),
            "iterations": iterations,
            "load": [before, load()]}


def figures_of(result: dict[str, Any]) -> list[list[Any]]:
    """Per campaign, per run: E and the reference deviations (what must be identical)."""
    return [[[s["E"], s["reference_rms"]] for s in c["iterations"]]
            for c in result["campaigns"]]


def alone(spec_path: Path) -> list[list[Any]]:
    """The figures of each case's campaign run alone, in this process."""
    from idhil.runtime.campaign.campaign import Campaign
    from idhil.runtime.config import schema as config_mod
    from idhil.runtime.sweep import spec as spec_mod

    spec = spec_mod.load(spec_path)
    out = []
    for case in spec.cases:
        camp = Campaign.in_memory(config_mod.parse(tomllib.loads(config_mod.dumps(case.cfg))))
        camp.run(spec.iterations)
        out.append([[s.E, s.reference_rms] for s in camp.summaries])
    return out


def scaling(tmp: Path, cases: int) -> dict[str, Any]:
    f = sweep_file(tmp / "many.toml", SCALING_WINDOW, SCALING_ITERATIONS,
                   list(range(1, cases + 1)))
    walls, results, loads = {}, {}, {}
    for n in (1, 2):
        before = load()
        wall, done = timed([*IDHIL, "sweep", str(f), "--workers", str(n), "--json", "--out",
                            str(tmp / f"many-{n}")])
        walls[n], results[n], loads[n] = wall, json.loads(done.stdout), [before, load()]
    per_hour = {n: 3600.0 * cases / walls[n] for n in walls}
    same = figures_of(results[1]) == figures_of(results[2]) == alone(f)
    return {"cases": cases, "window_s": list(SCALING_WINDOW),
            "iterations": SCALING_ITERATIONS, "wall_s": {str(n): walls[n] for n in walls},
            "per_hour": {str(n): per_hour[n] for n in per_hour},
            "speedup": per_hour[2] / per_hour[1], "identical": same,
            "load": {str(n): loads[n] for n in loads}}


def workers_of(pid: int) -> list[int]:
    """The local cluster's worker processes: the sweep's children multiprocessing spawned."""
    found = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    out = []
    for child in found.stdout.split():
        try:
            if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                out.append(int(child))
        except OSError:
            continue
    return out


def complete(out: Path) -> int:
    return sum(1 for _ in out.glob("case-*/case.json"))


def resilience(tmp: Path, cases: int) -> dict[str, Any]:
    f = sweep_file(tmp / "kill.toml", RESILIENCE_WINDOW, RESILIENCE_ITERATIONS,
                   list(range(1, cases + 1)))
    out = tmp / "kill"
    cmd = [*IDHIL, "sweep", str(f), "--workers", "2", "--out", str(out)]
    before = load()
    t0 = time.perf_counter()
    client = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed_worker = None
    while complete(out) < cases // 2:
        if client.poll() is not None:
            sys.exit("sweep bench: the sweep ended before it was killed")
        if killed_worker is None and complete(out) >= cases // 6:
            workers = workers_of(client.pid)
            if workers:
                killed_worker = workers[0]
                os.kill(killed_worker, signal.SIGKILL)
        time.sleep(0.2)
    client.send_signal(signal.SIGKILL)
    client.wait()
    at_kill = complete(out)
    wall, done = timed([*cmd, "--json"])
    result = json.loads(done.stdout)
    import pyarrow.parquet as pq

    rows = pq.read_table(result["table"]).num_rows
    ok = sum(c["status"] == "ok" for c in result["campaigns"])
    same = figures_of(result) == alone(f)
    return {"cases": cases, "window_s": list(RESILIENCE_WINDOW),
            "iterations": RESILIENCE_ITERATIONS, "worker_killed": killed_worker is not None,
            "complete_at_client_kill": at_kill, "ok_after_resume": ok, "table_rows": rows,
            "rows_expected": cases * (RESILIENCE_ITERATIONS + 1), "identical": same,
            "resume_wall_s": wall, "total_wall_s": time.perf_counter() - t0,
            "load": [before, load()]}


HOSTS_CASES = 8
SCHEDULER = "tcp://10.77.0.2:8786"  # the bed's "broker" node (tests/runtime/realtime/hosts)


def hosts(tmp: Path) -> dict[str, Any]:
    """The cluster path across two "hosts": a `dask scheduler` in one network namespace, a
    `dask worker` in each of two others, the sweep's client in a fourth (root: ip netns)."""
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root))
    from tests.runtime.realtime.hosts.bed import NODES, HostBed, unavailable

    why = unavailable()
    if why:
        return {"skipped": why}
    dask = str(Path(sys.executable).parent / "dask")
    f = sweep_file(tmp / "hosts.toml", SCALING_WINDOW, SCALING_ITERATIONS,
                   list(range(1, HOSTS_CASES + 1)))
    before = load()
    with HostBed() as bed:
        bed.spawn("broker", [dask, "scheduler", "--host", NODES["broker"], "--port", "8786",
                             "--no-dashboard"], log_file=tmp / "scheduler.log")
        for node in ("engine", "battery"):
            bed.spawn(node, [dask, "worker", SCHEDULER, "--nworkers", "1", "--nthreads", "1",
                             "--host", NODES[node], "--no-dashboard"],
                      log_file=tmp / f"{node}.log")
        ready = bed.run("vehicle", [sys.executable, "-c",
                                    "from distributed import Client; "
                                    f"Client('{SCHEDULER}', timeout=60)"
                                    ".wait_for_workers(2, timeout=120)"], timeout=200)
        if ready.returncode != 0:
            sys.exit(f"sweep bench: the bed's cluster did not come up: {ready.stderr[-300:]}")
        t0 = time.perf_counter()
        done = bed.run("vehicle", [*IDHIL, "sweep", str(f), "--scheduler", SCHEDULER,
                                   "--json", "--out", str(tmp / "hosts")], timeout=1800)
        wall = time.perf_counter() - t0
    if done.returncode != 0:
        sys.exit(f"sweep bench: the sweep across hosts failed: {done.stderr[-500:]}")
    result = json.loads(done.stdout)
    import pyarrow.parquet as pq

    used = sorted({r["worker"].split("//")[1].rsplit(":", 1)[0]
                   for r in pq.read_table(result["table"]).to_pylist()})
    return {"cases": HOSTS_CASES, "wall_s": wall, "workers": result["workers"],
            "hosts_used": used, "identical": figures_of(result) == alone(f),
            "ok": sum(c["status"] == "ok" for c in result["campaigns"]),
            "load": [before, load()]}


def markdown(data: dict[str, Any]) -> str:
    """The docs' table: each goal, what was measured, and under what load."""
    o, s, r = data["overhead"], data["scaling"], data["resilience"]

    def loads(pair: list[float]) -> str:
        return f"{pair[0]:.1f} -> {pair[1]:.1f}"

    lines = [
        f"Measured on {data['cores']} cores by bench/sweep.py; load: the 1-minute load "
        "average at the start and end of each part.",
        "",
        "| goal | measured | conditions | load |",
        "|---|---|---|---|",
        f"| overhead <= 1.05x | {o['ratio']:.3f}x (sweep {min(o['sweep_s']):.1f} s, "
        f"campaign {min(o['campaign_s']):.1f} s) | the default campaign (the whole cycle), "
        f"{o['iterations']} iterations, 1 worker | {loads(o['load'])} |",
        f"| scaling >= 1.8x | {s['speedup']:.2f}x ({s['per_hour']['1']:.0f} -> "
        f"{s['per_hour']['2']:.0f} campaigns/h) | {s['cases']} campaigns, window "
        f"{s['window_s'][0]:g}-{s['window_s'][1]:g} s, {s['iterations']} iterations, 1 vs 2 "
        f"workers | {loads(s['load']['1'])}; {loads(s['load']['2'])} |",
        f"| identical results | {'yes' if s['identical'] else 'NO'} | every run's E and "
        f"deviations: 1 worker, 2 workers, each campaign alone | |",
        f"| resumes, loses nothing | {r['ok_after_resume']}/{r['cases']} ok, "
        f"{r['table_rows']}/{r['rows_expected']} rows, "
        f"{'identical' if r['identical'] else 'DIFFERENT'} | worker "
        f"{'killed' if r['worker_killed'] else 'not killed'}, client killed at "
        f"{r['complete_at_client_kill']} complete; window {r['window_s'][1]:g} s, "
        f"{r['iterations']} iteration | {loads(r['load'])} |",
    ]
    h = data.get("hosts")
    if h and "skipped" not in h:
        lines.append(
            f"| cluster across hosts | {h['ok']}/{h['cases']} ok on {len(h['hosts_used'])} "
            f"hosts ({', '.join(h['hosts_used'])}), "
            f"{'identical' if h['identical'] else 'DIFFERENT'}, {h['wall_s']:.0f} s | "
            f"`dask scheduler` and two `dask worker`s in network namespaces of their own, "
            f"the client in a fourth | {loads(h['load'])} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--resilience-cases", type=int, default=RESILIENCE_CASES)
    ap.add_argument("--hosts", action="store_true",
                    help="also the cluster path across network namespaces (root)")
    ap.add_argument("--quick", action="store_true",
                    help="fewer campaigns (a check of the script; nothing published)")
    args = ap.parse_args()
    cases = 4 if args.quick else SCALING_CASES
    kill_cases = 8 if args.quick else args.resilience_cases
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = {"cores": len(os.sched_getaffinity(0)),
                "overhead": overhead(root, 1 if args.quick else OVERHEAD_ITERATIONS),
                "scaling": scaling(root, cases), "resilience": resilience(root, kill_cases)}
        if args.hosts:
            data["hosts"] = hosts(root)
    text = markdown(data)
    print(text, file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps(data))
    if not args.quick:
        publish("sweep", data, markdown)


if __name__ == "__main__":
    main()
