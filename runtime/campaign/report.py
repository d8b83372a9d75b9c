"""report.html of a campaign folder, with PNG plots made by matplotlib (Agg).

Plots follow the paper's figures: convergence of E (Fig. 11), battery power without ILC,
with ILC and in the zero-delay reference over a zoomed window (Fig. 12), the delays the
Internet link actually saw (Fig. 9) and the drive cycle (Fig. 10).

matplotlib is the `idhil[report]` extra, so that a rig site installs without the plotting
stack: where it is missing the report holds the tables without the plots, says so, and a
warning names the extra.
"""

from __future__ import annotations

import html
import json
import logging
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from idhil.runtime.campaign import outcome
from idhil.runtime.campaign.campaign import CampaignError, read_state
from idhil.runtime.campaign.guard_lines import fold
from idhil.runtime.records.run_record import load_npz

KPH = 3.6
NO_PLOTS = "matplotlib is not installed (pip install 'idhil[report]')"

log = logging.getLogger(__name__)


def _pyplot() -> Any | None:
    """matplotlib.pyplot on the Agg backend; None where matplotlib is not installed."""
    try:
        import matplotlib
    except ImportError:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_report(root: Path) -> Path:
    """report.html of the campaign in `root`; CampaignError (one line) for a folder whose
    files are not what the campaign wrote."""
    state = read_state(root)
    try:
        return _write(root, state)
    except (OSError, KeyError, TypeError, ValueError, zipfile.BadZipFile) as exc:
        raise CampaignError(f"{root}: cannot make the report: {type(exc).__name__}: "
                            f"{exc}") from None


def _write(root: Path, state: dict[str, Any]) -> Path:
    summaries: list[dict[str, Any]] = state["iterations"]
    done = [s for s in summaries if not s["aborted"]]
    figs: list[tuple[str, str]] = []
    plt = _pyplot()
    if plt is None:
        log.warning("report without plots: %s", NO_PLOTS)
    elif done:
        figs.append(("Convergence of the system error E (cf. paper Fig. 11)",
                     _convergence(plt, root, summaries)))
        first, last = done[0]["index"], done[-1]["index"]
        c0, _ = load_npz(root / f"iter-{first:03d}" / "coupling.npz")
        cn, sn = load_npz(root / f"iter-{last:03d}" / "coupling.npz")
        ref_path = root / "reference.npz"
        cref = load_npz(ref_path)[0] if ref_path.exists() else None
        own = root / f"iter-{last:03d}" / "reference.npz"  # the last run's, if it differs
        cref_n = load_npz(own)[0] if own.exists() else cref
        dt = done[0]["simulated_s"] / max(len(c0[next(iter(c0))]["sender"]), 1)
        if cref is not None and cref_n is not None:
            figs.append((f"Battery power: no ILC (run {first}), with ILC (run {last}), each "
                         "against its own zero-delay reference (cf. Fig. 12), and the "
                         "correction u applied to the desired battery power",
                         _battery_power(plt, root, (c0, cref), (cn, cref_n), dt)))
        figs.append(("One-way delays seen on each link, baseline run (cf. Fig. 9)",
                     _delays(plt, root, c0)))
        figs.append(("Drive cycle and vehicle speed (cf. Fig. 10)", _cycle(plt, root, sn, dt)))
    page = _page(root, state, summaries, figs, plotted=plt is not None)
    out = root / "report.html"
    out.write_text(page, encoding="utf-8")
    return out


def _convergence(plt: Any, root: Path, summaries: list[dict[str, Any]]) -> str:
    fig, ax = plt.subplots(figsize=(7, 4))
    done = [s for s in summaries if s["E_ratio"] is not None]
    idx = [s["index"] for s in done]
    ax.semilogy(idx, [s["E_ratio"] for s in done], "o-", lw=2,
                label="E / E$^0$ (all learned signals)")
    internet = [(s["index"], s["E_ratio_internet"]) for s in done
                if s.get("E_ratio_internet") is not None]
    if internet:
        ax.semilogy(*zip(*internet), "s-", lw=1.5,
                    label="E / E$^0$ over the Internet signals (paper Fig. 11)")
    floors = [(s["index"], s["floor_ratio"]) for s in done if s.get("floor_ratio")]
    if floors:
        ax.semilogy(*zip(*floors), "k+", ms=8, label="floor estimated from each pair of runs")
        ax.axhline(min(f for _, f in floors), color="k", ls="--", lw=1,
                   label="floor: the non-repeatable part (campaign estimate)")
    first = done[0] if done else None
    for name in list(summaries[0]["signals"]) if summaries else []:
        if first is None or not first["signals"][name]["norm"]:
            continue
        n0 = first["signals"][name]["norm"]
        ax.semilogy(idx, [s["signals"][name]["norm"] / n0 for s in done], ".--", alpha=0.5,
                    label=f"||e|| / ||e$^0$|| {name}")
    ax.axhline(0.3, color="grey", ls=":", label="paper: 70 % reduction")
    ax.set_xlabel("iteration")
    ax.set_ylabel("normalised error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return _save(plt, fig, root / "convergence.png")


def _battery_power(plt: Any, root: Path, run0: tuple[dict, dict], runn: tuple[dict, dict],
                   dt: float) -> str:
    (c0, r0), (cn, rn) = run0, runn
    p0, pn = c0["P_batt"]["sender"], cn["P_batt"]["sender"]
    pr0, prn = r0["P_batt"]["sender"], rn["P_batt"]["sender"]
    n = min(p0.size, pn.size, pr0.size, prn.size)
    dev = (p0[:n] - pr0[:n]) ** 2
    width = min(n, int(round(8.0 / dt)))
    rolling = np.convolve(dev, np.ones(width), mode="valid")
    start = int(np.argmax(rolling)) if rolling.size else 0
    sl = slice(start, start + width)
    t = np.arange(n) * dt
    fig, (ax, bx, ux) = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True,
                                     gridspec_kw={"height_ratios": [2, 1, 1]})
    ax.plot(t[sl], pr0[:n][sl] / 1e3, "k-", lw=3, alpha=0.4, label="zero-delay reference")
    ax.plot(t[sl], p0[:n][sl] / 1e3, "r-", lw=1, label="without ILC")
    ax.plot(t[sl], pn[:n][sl] / 1e3, "b--", lw=1.2, label="with ILC")
    ax.set_ylabel("battery power, kW")
    ax.legend(fontsize=8)
    bx.plot(t[sl], (p0[:n][sl] - pr0[:n][sl]) / 1e3, "r-", lw=1, label="without ILC")
    bx.plot(t[sl], (pn[:n][sl] - prn[:n][sl]) / 1e3, "b-", lw=1.2, label="with ILC")
    bx.set_ylabel("deviation, kW")
    bx.legend(fontsize=8)
    for label, c, style in (("without ILC", c0, "r-"), ("with ILC", cn, "b-")):
        if "P_batt_des" in c:
            ux.plot(t[sl], c["P_batt_des"]["correction"][:n][sl] / 1e3, style, lw=1, label=label)
    ux.set_ylabel("u on P_batt_des, kW")
    ux.set_xlabel("time, s")
    ux.legend(fontsize=8)
    for a in (ax, bx, ux):
        a.grid(True, alpha=0.3)
    return _save(plt, fig, root / "battery_power.png")


def _delays(plt: Any, root: Path, c0: dict) -> str:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for name, c in c0.items():
        lost = c["lost"].astype(bool) | ~np.isfinite(c["delay_ms"])
        d = c["delay_ms"][~lost]
        if d.size == 0:
            continue
        axes[0].hist(d, bins=80, histtype="step", label=name)
        span = min(3000, lost.size)
        shown = np.where(lost[:span], np.nan, c["delay_ms"][:span])  # a gap, not 0 ms
        (line,) = axes[1].plot(shown, lw=0.6, label=name)
        gone = np.flatnonzero(lost[:span])
        if gone.size:  # lost samples as marks above the trace, never as delays
            axes[1].plot(gone, np.full(gone.size, float(np.max(d)) * 1.05), "x", ms=3,
                         color=line.get_color(), label=f"{name}: lost ({gone.size})")
    axes[0].set_xlabel("one-way delay, ms")
    axes[0].set_ylabel("samples")
    axes[0].set_yscale("log")
    axes[1].set_xlabel("sample")
    axes[1].set_ylabel("delay, ms")
    for a in axes:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    return _save(plt, fig, root / "delays.png")


def _cycle(plt: Any, root: Path, sites: dict, dt: float) -> str:
    veh = sites["vehicle"]
    t = np.arange(veh.outputs.shape[0]) * dt
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(t, veh.signal("v_ref") * KPH, "k-", lw=1.5, label="cycle")
    ax.plot(t, veh.signal("v") * KPH, "c-", lw=0.8, label="vehicle (last run)")
    ax.set_xlabel("time, s")
    ax.set_ylabel("speed, kph")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(plt, fig, root / "cycle.png")


def _save(plt: Any, fig: Any, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


def _outcome(root: Path, summaries: list[dict[str, Any]], state: dict) -> str:
    """The opening: each signal's and physical output's deviation from the zero-delay run,
    last run against the uncompensated one, and E/E0 beside its floor (campaign.outcome)."""
    base = outcome.load(root)
    done = [s for s in summaries if not s["aborted"]]
    if base is None or not done:
        return ""
    e = html.escape
    body = "".join(
        f"<tr><td style='text-align:left'>{e(r.name)}</td><td>{e(r.unit)}</td>"
        f"<td>{r.uncompensated:.3f}</td><td>{r.last:.3f}</td>"
        f"<td>{'' if r.reduction is None else f'{r.reduction:.0%}'}</td></tr>"
        for r in outcome.rows(base, summaries))
    floor = state.get("floor_ratio")
    return (f"<p>Deviation from the zero-delay run after {done[-1]['index']} iterations, "
            f"against the uncompensated run ({e(outcome.DEVIATION_MEANS)}).</p>"
            "<table><tr><th>signal</th><th>unit</th><th>uncompensated</th><th>last run</th>"
            f"<th>down</th></tr>{body}</table>"
            f"<p>E/E<sup>0</sup> <b>{done[-1]['E_ratio']:.3f}</b> beside its floor "
            f"<b>{_num(floor)}</b> ({e(outcome.METRIC_MEANS)}).</p>")


def _page(
    root: Path, state: dict, summaries: list[dict[str, Any]], figs: list, plotted: bool
) -> str:
    e = html.escape
    rows = []
    names = list(summaries[0]["signals"]) if summaries else []
    for s in summaries:
        if s["aborted"]:
            rows.append(f"<tr><td>{s['index']}</td><td colspan='{len(names) + 3}'>aborted: "
                        f"{e(s['reason'])}</td></tr>")
            continue
        cells = "".join(f"<td>{s['signals'][n]['rms'] / 1e3:.4f}</td>" for n in names)
        dev = s["reference_rms"]
        phys = "".join(f"<td>{dev.get(k, float('nan')):.4f}</td>"
                       for k in ("v_kph", "SOC_pct", "fuel_g"))
        internet = s.get("E_ratio_internet")
        floor = s.get("floor_ratio")
        rows.append(f"<tr><td>{s['index']}</td><td>{s['E_ratio']:.4f}</td>"
                    f"<td>{_num(internet)}</td><td>{_num(floor)}</td>{cells}"
                    f"<td>{dev.get('P_batt', float('nan')) / 1e3:.4f}</td>{phys}"
                    f"<td>{s['wall_s']:.2f}</td></tr>")
    head = "".join(f"<th>{e(n)} error RMS, kW</th>" for n in names)
    events = [f"run {s['index']}: {line}" for s in summaries
              for line in fold(s.get("guard_events", []))]
    warnings = [c["message"] for s in summaries for c in s.get("convergence", {}).values()
                if not c["monotonic"]]
    links = summaries[0]["links"] if summaries else {}
    link_rows = "".join(
        f"<tr><td>{e(n)}</td>" + "".join(f"<td>{st.get(k, float('nan')):.4g}</td>" for k in
        ("delay_mean_ms", "delay_p50_ms", "delay_p99_ms", "delay_max_ms", "lost", "reordered",
         "age_max_steps", "stale_steps")) + "</tr>"
        for n, st in links.items())
    done = [s for s in summaries if s["E"] is not None]
    red = 1 - done[-1]["E"] / done[0]["E"] if len(done) > 1 else 0.0
    imgs = "".join(f"<h2>{e(title)}</h2><img src='{e(src)}' alt='{e(title)}'>"
                   for title, src in figs)
    if not plotted:
        imgs = f"<p class='no-plots'>No plots: {e(NO_PLOTS)}.</p>"
    extra = _extra_sections(root)
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>idhil campaign {e(root.name)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 6px;text-align:right}}img{{max-width:100%}}</style></head><body>
<h1>idhil campaign <code>{e(root.name)}</code></h1>
{_outcome(root, summaries, state)}
<p>{len(summaries)} runs; reduction of E after the last complete run: <b>{red:.2%}</b>.</p>
<p>Floor: the campaign's own estimate of the E/E<sup>0</sup> no law can go below (what does not repeat from run to run: noise, variation): <b>{_num(state.get("floor_ratio"))}</b>. Deviations: RMS against each run's own zero-delay reference.</p>
<table><tr><th>iteration</th><th>E/E<sup>0</sup></th><th>E/E<sup>0</sup> Internet</th><th>floor</th>{head}<th>P_batt deviation RMS, kW</th><th>speed, kph</th><th>SOC, %</th><th>fuel, g</th><th>wall s</th></tr>
{''.join(rows)}</table>
<h2>Guard events</h2><ul>{''.join(f'<li>{e(x)}</li>' for x in events) or '<li>none</li>'}</ul>
<h2>Convergence warnings</h2><ul>{''.join(f'<li>{e(x)}</li>' for x in warnings) or '<li>none</li>'}</ul>
<h2>Links, baseline run</h2><table><tr><th>link</th><th>mean ms</th><th>p50 ms</th><th>p99 ms</th><th>max ms</th><th>lost</th><th>reordered</th><th>max age, steps</th><th>stale steps</th></tr>{link_rows}</table>
{extra}{imgs}</body></html>
"""


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}"


def _extra_sections(root: Path) -> str:
    """Real-time runs: per iteration and site, the clock and the links as measured."""
    e = html.escape
    rows = []
    for f in sorted(root.glob("iter-*/realtime.json")):
        data = json.loads(f.read_text(encoding="utf-8"))
        offsets = data.get("clock_offsets", {})
        for site, meta in data.get("sites", {}).items():
            c = meta.get("clock", {})
            off = offsets.get(site, {})
            links = "; ".join(
                f"{n}: {st.get('delay_mean_ms', float('nan')):.2f}/"
                f"{st.get('delay_p99_ms', float('nan')):.2f} ms, lost {st.get('lost', 0):.0f}"
                for n, st in meta.get("links", {}).items() if "(sent)" not in n)
            drops = ", ".join(f"{k} {v}" for k, v in meta.get("drops", {}).items() if v) or "-"
            rows.append(
                f"<tr><td>{e(f.parent.name)}</td><td>{e(site)}</td>"
                f"<td>{c.get('p50_us', 0):.1f}</td><td>{c.get('p99_us', 0):.1f}</td>"
                f"<td>{c.get('max_us', 0):.0f}</td><td>{c.get('late_steps', 0)}</td>"
                f"<td>{c.get('missed', 0)}</td><td>{c.get('cpu_fraction', 0):.1%}</td>"
                f"<td>{off.get('offset_ms', float('nan')):.3f}/{off.get('rtt_ms', float('nan')):.3f}</td>"
                f"<td style='text-align:left'>{e(links)}</td><td>{e(drops)}</td></tr>")
            for ev in meta.get("events", []):
                rows.append(f"<tr><td></td><td></td><td colspan='9' style='text-align:left'>"
                            f"{e(ev.get('kind', ''))}: {e(str(ev.get('cause', '')))}</td></tr>")
    if not rows:
        return ""
    return ("<h2>Real-time statistics</h2><table><tr><th>run</th><th>site</th>"
            "<th>lateness p50 us</th><th>p99 us</th><th>max us</th><th>late steps</th>"
            "<th>missed</th><th>clock CPU</th><th>clock_offsets ms / rtt ms</th>"
            "<th>links received: mean/p99 delay</th><th>drops</th></tr>" + "".join(rows)
            + "</table>")
