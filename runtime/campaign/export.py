"""`idhil export`: a campaign's runs as files for test-cell tools, one file per run.

Each recorded run (`iter-NNN/coupling.npz`, and the zero-delay `reference.npz`) becomes
`<out>/iter-NNN.<ext>` (`reference.<ext>`) in the format of `records.export`; `--iteration N`
exports run N alone; `--time run|cycle|absolute` chooses the time axis; `--window T0:T1`
(s of the drive cycle, as `campaign --window` takes it) keeps those steps alone. The
campaign's frozen config gives the step of archives written before the time base was
recorded, the window and t0, and goes into every file; its summaries say which runs were
aborted and when each run started (`start_ns`, `start_clock`; the reference is aligned with
run 0).

Refused with one line (ExportError, CampaignError), before any file is written: a folder that
is not a campaign, `--out` naming a file, a run the campaign says is complete whose
coupling.npz is missing, and a record that is truncated or inconsistent (`ArchiveError`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from idhil.runtime.campaign.campaign import CampaignError, read_state
from idhil.runtime.config import schema as config_mod
from idhil.runtime.records.export import (
    FORMATS,
    TIME_AXES,
    ExportError,
    RunChannels,
    Timing,
    check_target,
    run_channels,
    write,
)
from idhil.runtime.records.provenance import START_REFERENCE, idhil_version
from idhil.runtime.records.run_record import ArchiveError, read_archive
from idhil.sim import cycle as cycles

_ITER = re.compile(r"iter-(\d+)")


def recorded_runs(root: Path) -> dict[int, Path]:
    """{iteration: its coupling.npz} for every run the folder holds a record of."""
    runs = {}
    for d in root.iterdir():
        m = _ITER.fullmatch(d.name)
        if m and (d / "coupling.npz").is_file():
            runs[int(m.group(1))] = d / "coupling.npz"
    return dict(sorted(runs.items()))


def export_campaign(
    root: Path, fmt: str, out: Path | None = None, iteration: int | None = None,
    axis: str = "run", window: tuple[float, float] | None = None,
) -> list[Path]:
    """Write the runs of campaign folder `root` in `fmt` into `out` (default <root>/export)
    on time axis `axis`, the steps of `window` (s of the drive cycle) alone if given;
    returns the files written. CampaignError for a folder that is not a
    campaign or lacks the iteration asked for, ExportError for an unknown format or axis, an
    `out` that is a file, a missing or unreadable record."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format '{fmt}' (expected {', '.join(FORMATS)})")
    if axis not in TIME_AXES:
        raise ExportError(f"unknown time axis '{axis}' (expected {', '.join(TIME_AXES)})")
    out = out if out is not None else root / "export"
    check_target(out)
    state = read_state(root)  # a changed or corrupted folder is refused here
    cfg = config_mod.load(root / "campaign.toml")
    config_text = (root / "campaign.toml").read_text(encoding="utf-8")
    summaries = {s["index"]: s for s in state.get("iterations", [])}
    runs = recorded_runs(root)
    missing = sorted(m for m in summaries if m not in runs)
    if missing and (iteration is None or iteration in missing):
        m = iteration if iteration is not None else missing[0]
        raise ExportError(f"{root / f'iter-{m:03d}' / 'coupling.npz'} is missing, though "
                          f"{root / 'state.json'} records run {m} as complete")
    if iteration is not None:
        if iteration not in runs:
            have = ", ".join(str(m) for m in runs) or "none"
            raise CampaignError(f"{root} has no recorded iteration {iteration} "
                                f"(recorded: {have})")
        selected = {f"iter-{iteration:03d}": (iteration, runs[iteration])}
    else:
        selected = {f"iter-{m:03d}": (m, p) for m, p in runs.items()}
        if (root / "reference.npz").is_file():
            selected["reference"] = (None, root / "reference.npz")
        if not selected:
            raise CampaignError(f"{root} holds no recorded run yet")
    made = []
    for label, (m, path) in selected.items():  # every record read and checked first
        summary = summaries.get(m if m is not None else 0)
        timing = _timing(axis, _t0(cfg, summary), summary, reference=m is None)
        meta = _meta(cfg, label, summaries.get(m) if m is not None else None)
        try:
            archive = read_archive(path)
        except ArchiveError as exc:
            raise ExportError(str(exc)) from None
        made.append((label, run_channels(archive, cfg.run.dt_s, meta, timing, config_text,
                                         window)))
    return _write_all(made, out, fmt)


def _write_all(made: list[tuple[str, RunChannels]], out: Path, fmt: str) -> list[Path]:
    written = []
    for label, run in made:
        written.extend(write(run, out / label, fmt))
    return written


def _t0(cfg: config_mod.Config, summary: dict[str, Any] | None) -> float:
    """The drive-cycle time of step 0 [s], as the run recorded it; for a campaign recorded
    before it was, the window's start, else the cycle's first time."""
    if summary is not None and isinstance(summary.get("t0_s"), int | float):
        return float(summary["t0_s"])
    if cfg.run.window_s:
        return float(cfg.run.window_s[0])
    try:
        return float(cycles.resolve(cfg.run.cycle).time_s[0])
    except cycles.CycleError:
        return 0.0  # the cycle file has moved since: the built-in cycles start at 0 s


def _timing(axis: str, t0: float, summary: dict[str, Any] | None, reference: bool) -> Timing:
    start = summary.get("start_ns") if summary is not None else None
    if not isinstance(start, int) or start <= 0:
        return Timing(axis, t0)  # type: ignore[arg-type]
    clock = START_REFERENCE if reference else str(summary.get("start_clock", ""))
    return Timing(axis, t0, start, clock)  # type: ignore[arg-type]


def _meta(cfg: config_mod.Config, label: str, summary: dict[str, Any] | None) -> dict[str, Any]:
    meta: dict[str, Any] = {"campaign": cfg.campaign.name, "run": label,
                            "dt_s": cfg.run.dt_s, "seed": cfg.run.seed,
                            "window_s": list(cfg.run.window_s) or "the whole cycle",
                            "idhil": idhil_version()}
    if label == "reference":
        meta["note"] = "zero network delay between the sites"
    if summary is not None:
        meta["aborted"] = bool(summary.get("aborted"))
        if summary.get("reason"):
            meta["reason"] = summary["reason"]
        if summary.get("E_ratio") is not None:
            meta["E_ratio"] = summary["E_ratio"]
    return meta

