"""Lockstep speed: one case-study run of the shipped cycle at 10 ms steps.

Reports simulated seconds per wall second (real-time factor) of a whole run, and the cost per
step of each site, measured by replaying each site's pure step function alone over the inputs
it received in that run (so the runner's own overhead is what remains). Also the cost of the
zero-delay reference run, which iterates each step to a fixed point. For the rigs as they
are (the default: sensor noise, current and speed loops), for ideal rigs, and for the rigs as
they are with no predictor (the vehicle then makes no forecast: what the forecast costs).
Runs are made as a campaign makes them, with the receivers' predictors.

    python bench/lockstep.py [--json] [--repeat N] [--window A:B]

Publishes docs/figures/lockstep.json and .md (bench/figures.py).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

from figures import conditions, conditions_line, publish

from idhil.runtime.clocks import lockstep
from idhil.runtime.config import schema as config
from idhil.runtime.sites import case_study


def best_of(n: int, fn) -> float:  # noqa: ANN001
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def measure(cfg: config.Config, repeat: int) -> dict:
    cs = case_study.build(cfg)
    sch, pred = cs.schedules(0), cs.predictors()
    rec = lockstep.run(cs.sites, cs.links, sch, predictors=pred)
    wall = best_of(repeat, lambda: lockstep.run(cs.sites, cs.links, sch, predictors=pred))
    n = cs.steps
    per_site = {}
    for site in cs.sites:
        inputs = [tuple(row) for row in rec.sites[site.name].inputs.tolist()]

        def replay(site=site, inputs=inputs) -> None:  # noqa: ANN001
            s = site.initial_state()
            step = site.step
            for k, x in enumerate(inputs):
                s, _ = step(s, k, x)

        per_site[site.name] = best_of(repeat, replay) / n * 1e6
    ref_sch = cs.schedules(0, zero_delay=True)
    ref_sites = cs.reference_sites()
    ref_wall = best_of(max(1, repeat // 2), lambda: lockstep.run(ref_sites, cs.links, ref_sch))
    simulated = n * cs.cfg.run.dt_s
    return {
        "steps": n,
        "simulated_s": simulated,
        "wall_s": wall,
        "realtime_factor": simulated / wall,
        "us_per_step": wall / n * 1e6,
        "site_us_per_step": per_site,
        "runner_us_per_step": wall / n * 1e6 - sum(per_site.values()),
        "reference_wall_s": ref_wall,
        "reference_realtime_factor": simulated / ref_wall,
    }


LABELS = {"as_they_are": "rigs as they are (default)", "ideal": "ideal rigs",
          "as_they_are_no_predictor": "rigs as they are, `ilc.predictor = \"none\"`"}


def markdown(data: dict) -> str:
    """The table docs/benchmarks.md shows: one row per case, best of `repeat` runs."""
    rows = data["cases"]
    sites = list(next(iter(rows.values()))["site_us_per_step"])
    head = ("| case | real-time factor | us/step | "
            + " | ".join(f"{s} us/step" for s in sites)
            + " | runner us/step | zero-delay reference, real-time factor |")
    lines = [head, "|" + "---|" * (5 + len(sites))]
    for label, r in rows.items():
        lines.append(
            f"| {LABELS.get(label, label)} | {r['realtime_factor']:.0f}x | "
            f"{r['us_per_step']:.1f} | "
            + " | ".join(f"{r['site_us_per_step'][s]:.1f}" for s in sites)
            + f" | {r['runner_us_per_step']:.1f} | {r['reference_realtime_factor']:.0f}x |")
    first = next(iter(rows.values()))
    lines += ["", f"One run of the shipped cycle ({first['steps']} steps, "
              f"{first['simulated_s']:.0f} s simulated), best of {data['repeat']}. "
              + conditions_line(data)]
    return "\n".join(lines)


def main() -> None:

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--window", metavar="A:B",
                    help="a window of the cycle, s (default: the whole cycle; CI's short run)")
    args = ap.parse_args()
    cfg = config.default()
    if args.window:
        cfg = config.with_overrides(cfg, window=[float(x) for x in args.window.split(":")])
    results = {"as_they_are": measure(cfg, args.repeat),
               "ideal": measure(replace(cfg, rig=replace(cfg.rig, ideal=True)), args.repeat),
               "as_they_are_no_predictor": measure(
                   replace(cfg, ilc=replace(cfg.ilc, predictor="none")), args.repeat)}
    out = sys.stderr if args.json else sys.stdout
    for label, r in results.items():
        print(f"lockstep, shipped cycle, rigs {label.replace('_', ' ')}: {r['steps']} steps of "
              f"{cfg.run.dt_s * 1e3:g} ms ({r['simulated_s']:.0f} s simulated)", file=out)
        print(f"  whole run        {r['wall_s']:8.3f} s   {r['realtime_factor']:7.0f}x real time"
              f"   {r['us_per_step']:6.2f} us/step", file=out)
        for name, us in r["site_us_per_step"].items():
            print(f"  site {name:<10}  {us:6.2f} us/step", file=out)
        print(f"  runner overhead  {r['runner_us_per_step']:6.2f} us/step", file=out)
        print(f"  zero-delay reference {r['reference_wall_s']:6.3f} s   "
              f"{r['reference_realtime_factor']:7.0f}x real time", file=out)
    if args.json:
        print(json.dumps(results))
    publish("lockstep", {"repeat": args.repeat, "conditions": conditions(), "cases": results},
            markdown)


if __name__ == "__main__":
    main()
