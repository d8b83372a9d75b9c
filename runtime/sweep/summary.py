"""summary.html of a sweep: a table of its cases and plots, in the campaign report's style.

Plots: the reduction of E after each campaign's last run against each axis (a number axis
on its scale, any other one by its values), and the convergence of E/E^0 by case. Without
matplotlib (the `idhil[report]` extra) the page holds the table and says why it has no
plots.
"""

from __future__ import annotations

import html
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from idhil.runtime.campaign.report import NO_PLOTS, pyplot

log = logging.getLogger(__name__)

LEGEND_MAX = 12  # convergence curves beyond this many cases go without a legend entry


def write_summary(out: Path, name: str, axes: Sequence[str],
                  cases: Sequence[dict[str, Any]]) -> Path:
    """<out>/summary.html (and its PNGs) for the cases' outcomes (task.run_case's dicts)."""
    cases = sorted(cases, key=lambda c: c["index"])
    plt = pyplot()
    figs: list[tuple[str, str]] = []
    ok = [c for c in cases if c["status"] == "ok" and c.get("summaries")]
    if plt is None:
        log.warning("sweep summary without plots: %s", NO_PLOTS)
    elif ok:
        for i, axis in enumerate(axes):
            figs.append((f"Reduction of E after the last run against {axis}",
                         _against(plt, out / f"reduction-{i}.png", axis, ok)))
        figs.append(("Convergence of E/E<sup>0</sup> by case", _convergence(
            plt, out / "convergence.png", ok)))
    page = _page(name, axes, cases, figs, plt is not None)
    path = out / "summary.html"
    path.write_text(page, encoding="utf-8")
    return path


def reduction(case: dict[str, Any]) -> float | None:
    """1 - E^last / E^0 of a case's campaign (None where it formed no E)."""
    res = case.get("result") or {}
    return res.get("reduction")


def _against(plt: Any, path: Path, axis: str, cases: Sequence[dict[str, Any]]) -> str:
    pts = [(c["case"].get(axis), reduction(c)) for c in cases]
    pts = [(x, y) for x, y in pts if x is not None and y is not None]
    fig, ax = plt.subplots(figsize=(7, 3.8))
    numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x, _ in pts)
    if numeric:
        ax.plot([x for x, _ in pts], [100 * y for _, y in pts], "o", alpha=0.7)
    else:
        labels = list(dict.fromkeys(str(x) for x, _ in pts))
        ax.plot([labels.index(str(x)) for x, _ in pts], [100 * y for _, y in pts], "o",
                alpha=0.7)
        ax.set_xticks(range(len(labels)))
        ax.set_xticklabels(labels, rotation=20, ha="right", fontsize=7)
    ax.axhline(70, color="grey", ls=":", label="paper: 70 % reduction")
    ax.set_xlabel(axis)
    ax.set_ylabel("reduction of E after the last run, %")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    return _save(plt, fig, path)


def _convergence(plt: Any, path: Path, cases: Sequence[dict[str, Any]]) -> str:
    fig, ax = plt.subplots(figsize=(7, 4))
    for n, c in enumerate(cases):
        done = [s for s in c["summaries"] if s.get("E_ratio") is not None]
        label = _label(c) if n < LEGEND_MAX else None
        ax.semilogy([s["index"] for s in done], [s["E_ratio"] for s in done], ".-", lw=1,
                    alpha=0.7, label=label)
    ax.axhline(0.3, color="grey", ls=":", label="paper: 70 % reduction")
    ax.set_xlabel("iteration")
    ax.set_ylabel("E / E$^0$")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6)
    return _save(plt, fig, path)


def _save(plt: Any, fig: Any, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.name


def _label(c: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in c["case"].items()) or f"case {c['index']}"


def _num(x: float | None, fmt: str = ".4f") -> str:
    return "-" if x is None else format(x, fmt)


def _page(name: str, axes: Sequence[str], cases: Sequence[dict[str, Any]],
          figs: list[tuple[str, str]], plotted: bool) -> str:
    e = html.escape
    head = "".join(f"<th>{e(a)}</th>" for a in axes)
    rows = []
    for c in cases:
        values = "".join(f"<td>{e(str(c['case'].get(a, '')))}</td>" for a in axes)
        last = (c.get("summaries") or [{}])[-1]
        red = reduction(c)
        res = c.get("result") or {}
        folder = Path(c.get("folder", ""))
        link = (f"<a href='{e(folder.name)}/report.html'>{e(folder.name)}</a>"
                if c["status"] == "ok" else e(folder.name))
        status = "ok" if c["status"] == "ok" else f"failed: {e(c.get('error', ''))}"
        dev = (last.get("reference_rms") or {}).get("P_batt")
        rows.append(
            f"<tr><td>{c['index']}</td>{values}<td style='text-align:left'>{status}</td>"
            f"<td>{_num(red, '.2%') if red is not None else '-'}</td>"
            f"<td>{_num(last.get('E_ratio'))}</td><td>{_num(last.get('E_ratio_internet'))}</td>"
            f"<td>{_num(res.get('floor_ratio'))}</td>"
            f"<td>{_num(None if dev is None else dev / 1e3)}</td>"
            f"<td>{_num(c.get('wall_s'), '.1f')}</td><td>{e(c.get('worker', ''))}</td>"
            f"<td>{link}</td></tr>")
    ok = sum(c["status"] == "ok" for c in cases)
    imgs = "".join(f"<h2>{title}</h2><img src='{e(src)}' alt='{e(title)}'>"
                   for title, src in figs)
    if not plotted:
        imgs = f"<p class='no-plots'>No plots: {e(NO_PLOTS)}.</p>"
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>idhil sweep {e(name)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 6px;text-align:right}}img{{max-width:100%}}</style></head><body>
<h1>idhil sweep <code>{e(name)}</code></h1>
<p>{len(cases)} campaigns: {ok} ok, {len(cases) - ok} failed. The table of every run: <code>sweep.parquet</code>. Deviations: RMS against each run's own zero-delay reference.</p>
<table><tr><th>case</th>{head}<th>status</th><th>reduction</th><th>E/E<sup>0</sup> last</th><th>E/E<sup>0</sup> Internet</th><th>floor</th><th>P_batt deviation RMS, kW</th><th>wall s</th><th>worker</th><th>campaign</th></tr>
{''.join(rows)}</table>
{imgs}</body></html>
"""
