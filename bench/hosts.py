"""Across hosts and clocks, measured: a real-time campaign on the multi-host bed (root).

Each site and the broker in a network namespace of its own (tests/runtime/realtime/hosts),
TLS from `idhil secure init`, each site on its own wall clock (libfaketime: vehicle on time,
engine +180 ms and +40 ppm, battery -250 ms and -30 ppm; `--one-clock`: all on time). One
campaign, `--window 0:60 --iterations 4` by default. Per run:

- start spread: the sites' step-0 deadlines on the true clock (CLOCK_MONOTONIC, shared by
  the namespaces), max minus min, and when step 0 actually began (adds the step clock's
  lateness on this loaded 2-core machine);
- offset-estimate error: each site's estimate (at arming) minus its true offset at step 0
  (its wall clock minus true time, stamped at the same instant), the largest over the sites,
  and the stated bound (half the kept round trip);
- drift measured between the run's first and last estimate, and the one-way-delay error
  bound the run recorded for the Internet link;
- E and E_ratio of the run; for run 0 the agreement with lockstep (the one-host bounds).

Prints a table, writes bench/results/hosts.json.

    sudo python bench/hosts.py [--window 0:60] [--iterations 4] [--plane mqtt|udp]
                               [--one-clock]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.runtime.realtime.agreement import agreement  # noqa: E402
from tests.runtime.realtime.hosts.bed import HostBed, unavailable  # noqa: E402
from tests.runtime.realtime.hosts.bed_campaign import (  # noqa: E402
    CLOCKS,
    ONE_CLOCK,
    BedCampaign,
    realtime_json,
    run_wall_minus_monotonic_ns,
    true_offsets_ms,
)


def run_row(rt: dict, it: dict) -> dict:
    metas = rt["sites"]
    deadlines = [m["clock"]["step0_deadline_monotonic_ns"] for m in metas.values()]
    began = [m["clock"]["step0_monotonic_ns"] for m in metas.values()]
    truth = true_offsets_ms(rt, run_wall_minus_monotonic_ns(rt))
    est = rt["clock_offsets"]  # a site that never answered has none (and started at +0)
    errors = {s: est[s]["offset_ms"] - truth[s] if s in est else float("nan") for s in truth}
    bounds = {s: est[s]["rtt_ms"] / 2 if s in est else float("nan") for s in truth}
    return {
        "iteration": it["index"], "E": it["E"], "E_ratio": it["E_ratio"],
        "aborted": it["aborted"],
        "start_spread_ms": (max(deadlines) - min(deadlines)) / 1e6,
        "step0_began_spread_ms": (max(began) - min(began)) / 1e6,
        "offset_error_ms": errors, "offset_bound_ms": bounds,
        "drift_ppm": {s: v["drift_ppm"] for s, v in rt["clock_sync"].items()},
        "estimates": {s: len(v["estimates"]) for s, v in rt["clock_sync"].items()},
        "delay_error_bound_ms": rt["one_way_delays"]["P_batt_des"]["error_bound_ms"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", default="0:60")
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--plane", choices=("mqtt", "udp"), default="mqtt")
    ap.add_argument("--one-clock", action="store_true", help="every site on true time")
    args = ap.parse_args()
    why = unavailable()
    if why:
        print(why, file=sys.stderr)
        return 2
    folder = Path(tempfile.mkdtemp(prefix="idhil-bed-"))
    t0 = time.monotonic()
    try:
        with HostBed() as bed:
            camp = BedCampaign(bed, folder, ONE_CLOCK if args.one_clock else CLOCKS,
                               data_plane=args.plane)
            result = camp.run_all(["--window", args.window, "--iterations",
                                   str(args.iterations)], timeout_s=3600)
        root = Path(result["out"])
        rows = [run_row(realtime_json(root, it["index"]), it)
                for it in result["iterations"]]
        agree = agreement(root)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    print(f"bed campaign, window {args.window}, {args.iterations} iterations, data plane "
          f"{args.plane}, {'one clock' if args.one_clock else 'differing clocks'}: "
          f"{time.monotonic() - t0:.0f} s")
    print("run  E_ratio  start spread ms (began)  offset error ms (bound)        drift ppm"
          "            delay bound ms")
    for r in rows:
        err = max(r["offset_error_ms"].values(), key=abs)
        bound = max(r["offset_bound_ms"].values())
        drift = " ".join(f"{s[0]}{v:+.0f}" for s, v in r["drift_ppm"].items())
        print(f"{r['iteration']:>3}  {r['E_ratio']:7.3f}  {r['start_spread_ms']:6.3f} "
              f"({r['step0_began_spread_ms']:6.3f})        {err:+.3f} ({bound:.3f})"
              f"               {drift:<20} {r['delay_error_bound_ms']:.3f}")
    a = agree.as_dict()
    print(f"run 0 against lockstep: ages equal at {a['age_share']:.1%} of steps (>= 80 %); "
          f"median |dP_batt| {a['median_gap_w']:.1f} W ({a['median_gap_w'] / a['effect_w']:.1%} "
          f"of the network's effect, < 10 %); energy gap {a['energy_gap_j']:.0f} J "
          f"({a['energy_gap_j'] / a['energy_effect_j']:.1%}, < 10 %): "
          f"{'within' if agree.within_bounds() else 'OUTSIDE'} the one-host bounds")
    out = Path(os.environ.get("IDHIL_BENCH_RESULTS") or ROOT / "bench" / "results")
    out.mkdir(parents=True, exist_ok=True)
    (out / "hosts.json").write_text(json.dumps(
        {"args": vars(args), "runs": rows, "agreement": a,
         "within_bounds": agree.within_bounds(), "reduction": result.get("reduction")},
        indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
