"""Where a bench script puts the figures that docs/ shows, so that none is typed by hand.

A bench script `bench/NAME.py` defines `markdown(data: dict) -> str` (its table, made from
what it measured and nothing else) and, when it has measured, calls
`publish("NAME", data, markdown)`. That writes two files side by side:

    docs/figures/NAME.json   what was measured, with "bench": "NAME" added
    docs/figures/NAME.md     markdown(data): the table docs/ includes

A variant of a run (another seed, a selection of rows) passes `name="NAME-variant"`; the
"bench" key still names the script. `tests/test_figures.py` rebuilds every committed table
from its JSON with its script's `markdown` and fails when the two differ.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

FIGURES = Path(__file__).resolve().parents[1] / "docs" / "figures"
# tests/test_benches.py runs every script with small parameters: their figures go elsewhere.
FIGURES_ENV = "IDHIL_FIGURES_DIR"


def publish(bench: str, data: dict[str, Any], markdown: Callable[[dict[str, Any]], str],
            name: str | None = None) -> Path:
    """Write docs/figures/<name or bench>.json and .md (or into $IDHIL_FIGURES_DIR);
    returns the .md's path."""
    figures = Path(os.environ.get(FIGURES_ENV) or FIGURES)
    figures.mkdir(parents=True, exist_ok=True)
    stem = name or bench
    data = {"bench": bench, **data}
    (figures / f"{stem}.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    md = figures / f"{stem}.md"
    md.write_text(markdown(data).rstrip("\n") + "\n", encoding="utf-8")
    return md


def conditions() -> dict[str, Any]:
    """What a figure holds under: the machine's cores and load, the Python, the date (UTC).

    A bench adds this to its data as "conditions", and its table says it: a timing measured
    on a loaded two-core machine is not one measured on a quiet workstation.
    """
    load1, load5, _ = os.getloadavg()
    return {"date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"),
            "cpus": os.cpu_count(), "load_1m": round(load1, 2), "load_5m": round(load5, 2),
            "python": platform.python_version(), "machine": platform.machine()}


def conditions_line(data: dict[str, Any]) -> str:
    """One line of markdown naming the conditions a table's figures were measured under."""
    c = data.get("conditions") or {}
    if not c:
        return ""
    return (f"*Measured {c['date']} on {c['cpus']} cores ({c['machine']}, Python {c['python']}), "
            f"load average {c['load_1m']:g} (1 min) / {c['load_5m']:g} (5 min).*")
