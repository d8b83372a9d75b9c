"""What a campaign achieved, said the way a user asks it: how far each coupling signal and
each physical output (vehicle speed, SOC, fuel used) ended from the zero-delay run, against
how far the delay alone puts them; then the paper's E/E0 beside its floor.

The yardstick is the uncompensated run: run 0's conditions and delays with receivers that
hold the newest sample, no predictor and no feedforward (what bench/fidelity.py calls
uncompensated), measured against run 0's zero-delay reference. It costs one more lockstep
run, made after the campaign and kept in `uncompensated.json` for the report.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from idhil.runtime.campaign.campaign import Campaign, reference_deviation, write_json

UNCOMPENSATED_FILE = "uncompensated.json"
PHYSICAL = {"v_kph": ("speed", "kph", 1.0), "SOC_pct": ("SOC", "%", 1.0),
            "fuel_g": ("fuel", "g", 1.0)}
DEVIATION_MEANS = ("deviation: the RMS difference from the zero-delay run, what the coupled "
                   "system does with no network; uncompensated: receivers holding the newest "
                   "sample, no predictor, no feedforward, what the delay alone does")
METRIC_MEANS = ("the paper's metric: the coupling error, sent less applied, against run 0's; "
                "the floor is what no law removes: noise and variation that do not repeat "
                "from run to run")


@dataclass(frozen=True, slots=True)
class Row:
    name: str  # as the user reads it: the signal, or speed/SOC/fuel
    unit: str
    uncompensated: float  # in `unit`
    last: float  # in `unit`

    @property
    def reduction(self) -> float | None:
        return 1.0 - self.last / self.uncompensated if self.uncompensated > 0 else None


def uncompensated(camp: Campaign) -> dict[str, float]:
    """The uncompensated run's deviations from run 0's zero-delay reference, in
    reference_deviation's keys and units (W, kph, %, g)."""
    bare = Campaign.in_memory(replace(camp.cfg, ilc=replace(camp.cfg.ilc, predictor="none")))
    record, _ = bare.run_lockstep(0)
    return reference_deviation(record, camp.reference(0))


def save(root: Path, base: dict[str, float]) -> None:
    write_json(root / UNCOMPENSATED_FILE, base)


def load(root: Path) -> dict[str, float] | None:
    path = root / UNCOMPENSATED_FILE
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None


def rows(base: dict[str, float], iterations: list[dict[str, Any]]) -> list[Row]:
    """One row per coupling signal (kW) and physical output, for the last complete run."""
    done = [s for s in iterations if not s["aborted"]]
    if not done:
        return []
    last = done[-1]["reference_rms"]
    out = []
    for key, value in base.items():
        if key not in last:
            continue
        name, unit, scale = PHYSICAL.get(key, (key, "kW", 1e-3))
        out.append(Row(name, unit, value * scale, last[key] * scale))
    return out


def closing_lines(base: dict[str, float], result: dict[str, Any]) -> list[str]:
    """The lines a campaign ends with on stderr."""
    table = rows(base, result["iterations"])
    done = [s for s in result["iterations"] if not s["aborted"]]
    if not table or not done:
        return []
    lines = [f"deviation from the zero-delay run after {done[-1]['index']} iterations, "
             "against the uncompensated run:"]
    width = max(len(r.name) for r in table)
    for r in table:
        red = "" if r.reduction is None else f"  {-r.reduction:+.0%}"
        lines.append(f"  {r.name:<{width}}  {r.uncompensated:8.3g} -> {r.last:8.3g} "
                     f"{r.unit:<3}{red}")
    lines.append(f"  ({DEVIATION_MEANS})")
    floor = result.get("floor_ratio")
    lines.append(f"E/E0 {done[-1]['E_ratio']:.3f} beside its floor "
                 f"{'unknown' if floor is None else f'{floor:.3f}'} ({METRIC_MEANS})")
    return lines
