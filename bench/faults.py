"""The fault matrix, measured: time from a fault's detection to the device's safe set point.

Runs tests/runtime/realtime/test_faults.py (real mosquitto, three site processes, both rigs
as stand-ins over TCP, CAN/socketcand and a pseudo-terminal) and collects what each row
measured: for each device, the time from the first trip, e-stop or abort event its site
recorded to the first safe set point its stand-in logged. Each figure is printed as soon as
its row has recorded it; the table at the end gives the median per row and device, and
bench/results/faults.json keeps every figure.

The whole matrix takes several minutes (each row is a two-run real-time campaign); it is
bounded by --budget (seconds, the rows not reached by then are named and left out) and each
row by --row-timeout. --quick runs one row (a stand-in device raising an error), as CI does.

    python bench/faults.py [-k ROW] [--quick] [--budget S] [--row-timeout S]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
QUICK = "stand_in_device_raising"


def new_rows(path: Path, seen: int) -> list[dict]:
    """The figures recorded after the first `seen` (a line being written is left for later)."""
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    return [json.loads(x) for x in lines[seen:] if x.endswith("\n")]


def stop_group(proc: subprocess.Popen[bytes]) -> None:
    """End pytest and the site processes it started (one process group: started here)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
            proc.wait(timeout=10)
            return
        except subprocess.TimeoutExpired:
            continue
        except ProcessLookupError:
            return


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", default="", help="only the rows matching (pytest -k)")
    ap.add_argument("--quick", action="store_true", help=f"one row only (-k {QUICK!r})")
    ap.add_argument("--budget", type=float, default=900.0,
                    help="stop after this many seconds with the rows measured so far")
    ap.add_argument("--row-timeout", type=float, default=300.0, help="per row, seconds")
    args = ap.parse_args()
    select = QUICK if args.quick and not args.k else args.k
    results = Path(os.environ.get("IDHIL_BENCH_RESULTS") or ROOT / "bench" / "results")
    rows: list[dict] = []
    t0 = time.monotonic()
    over_budget = False
    print(f"{'fault row':58} {'device':7} {'to safe, ms':>12}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "times.jsonl"
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "slow",
               "--timeout", f"{args.row_timeout:g}",
               str(ROOT / "tests/runtime/realtime/test_faults.py")]
        if select:
            cmd += ["-k", select]
        log = (Path(tmp) / "pytest.log").open("wb")
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                env={**os.environ, "IDHIL_FAULT_TIMES": str(out)},
                                start_new_session=True)
        try:
            while proc.poll() is None:
                time.sleep(0.5)
                for r in new_rows(out, len(rows)):
                    rows.append(r)
                    print(f"{r['row']:58} {r['device']:7} {r['ms']:12.1f}", flush=True)
                if time.monotonic() - t0 > args.budget:
                    over_budget = True
                    stop_group(proc)
        finally:
            if proc.poll() is None:
                stop_group(proc)
            log.close()
        rows += new_rows(out, len(rows))
        summary = (Path(tmp) / "pytest.log").read_text(errors="replace").strip().splitlines()
    table: dict[tuple[str, str], list[float]] = {}
    for r in rows:
        table.setdefault((r["row"], r["device"]), []).append(r["ms"])
    print(f"median over {len(rows)} figures, {time.monotonic() - t0:.0f} s"
          f"{' (stopped at the budget)' if over_budget else ''}:")
    for (row, device), ms in sorted(table.items()):
        print(f"{row:58} {device:7} {statistics.median(ms):12.1f}")
    print(f"pytest: {summary[-1] if summary else 'no output'}")
    results.mkdir(parents=True, exist_ok=True)
    (results / "faults.json").write_text(json.dumps(rows, indent=1))
    if over_budget:
        return 0 if rows else 1
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
