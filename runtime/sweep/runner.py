"""A sweep from its spec to its folder: the cases on the engine, the table, the summary.

    <out>/sweep.toml        the SWEEP.toml as given (what was asked)
    <out>/sweep.json        the sweep's identity and cases (what resuming checks)
    <out>/case-NNN/         each campaign's folder, as `idhil campaign` writes it, with
                            case.json (its outcome) once it is complete
    <out>/sweep.parquet     the table (runtime.sweep.table)
    <out>/summary.html      the summary with its plots (runtime.sweep.summary)

Running a sweep into a folder that holds it already runs only the cases not complete: a
campaign interrupted mid-way resumes from its state.json (runtime.sweep.task). A folder that
holds another sweep is refused.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, TextIO

from idhil.runtime.sweep.engine import NO_DASK, Engine, SweepError
from idhil.runtime.sweep.progress import SweepProgress
from idhil.runtime.sweep.spec import SweepSpec
from idhil.runtime.sweep.table import rows, write_parquet
from idhil.runtime.sweep.task import CASE_FILE, CaseTask, completed, run_case

MANIFEST = "sweep.json"


def tasks(spec: SweepSpec, out: Path, report: bool = True) -> list[CaseTask]:
    """The cases as the workers run them, each in <out>/<case folder>."""
    out = out.resolve()
    return [CaseTask(c.index, c.values,
                     replace(c.cfg, campaign=replace(c.cfg.campaign, out=str(out))),
                     str(out / c.folder), spec.iterations, spec.replays, report)
            for c in spec.cases]


def prepare(spec: SweepSpec, out: Path, source: Path | None) -> None:
    """Make `out` the sweep's folder, or check that it already is; SweepError if it holds
    something else."""
    digest = hashlib.sha256(spec.identity().encode()).hexdigest()
    manifest = out / MANIFEST
    if manifest.is_file():
        try:
            held = json.loads(manifest.read_text(encoding="utf-8")).get("identity")
        except (OSError, ValueError, AttributeError):
            held = None
        if held != digest:
            raise SweepError(f"{out} holds another sweep (its sweep.toml); give another --out")
        return
    if out.exists() and any(out.iterdir()):
        raise SweepError(f"{out} already holds something that is not this sweep; "
                         "give another --out")
    out.mkdir(parents=True, exist_ok=True)
    if source is not None:
        shutil.copyfile(source, out / "sweep.toml")
    write_json(manifest, {"name": spec.name, "identity": digest, "axes": list(spec.axes),
                          "cases": [{"index": c.index, "case": c.values, "folder": c.folder}
                                    for c in spec.cases]})


def run_sweep(spec: SweepSpec, out: Path, source: Path | None = None,
              scheduler: str | None = None, workers: int | None = None,
              stream: TextIO | None = None) -> dict[str, Any]:
    """Run every case not complete in `out`, then write the table and the summary; the
    `idhil sweep --json` object."""
    t0 = time.perf_counter()
    require_dask()
    engine = Engine(scheduler, workers)  # refuses what cannot be, before a folder is made
    out = out.resolve()
    prepare(spec, out, source)
    all_tasks = tasks(spec, out)
    outcomes: dict[int, dict[str, Any]] = {}
    for t in all_tasks:
        done = completed(Path(t.folder))
        if done is not None:
            outcomes[t.index] = done
    todo = [t for t in all_tasks if t.index not in outcomes]
    labels = {c.index: c.label() for c in spec.cases}
    progress = SweepProgress(len(all_tasks), len(outcomes), stream)
    with engine:
        n_workers = engine.workers()
        if engine.dashboard:
            progress.say(f"dashboard: {engine.dashboard}")
        progress.say(f"sweep {out}: {len(all_tasks)} campaigns, {len(todo)} to run "
                     f"({len(outcomes)} complete), on {n_workers} workers")
        by_key = {Path(t.folder).name: t for t in todo}
        for done in engine.map(run_case, todo, list(by_key),
                               tick=lambda _n, running: progress.tick(running)):
            task = by_key[done.key]
            value = done.value if done.value is not None else _lost(task, done.error)
            outcomes[task.index] = value
            progress.case_done(labels[task.index], value["status"] == "ok", value["error"],
                               value.get("wall_s", 0.0), value.get("worker", ""))
        n_workers = max(n_workers, engine.workers())
        progress.close()
        cases = [outcomes[t.index] for t in all_tasks]
        table = write_parquet(rows(cases, spec.axes), out / "sweep.parquet")
        # On a worker: it has the plotting stack loaded (each case wrote its report).
        summary = engine.call(_summary, out, spec.name, spec.axes, cases)
    failed = sum(c["status"] != "ok" for c in cases)
    progress.say(f"sweep {out}: {len(cases) - failed} ok, {failed} failed; table {table}, "
                 f"summary {summary}")
    return {
        "campaigns": [{"case": c["case"], "folder": c["folder"], "status": c["status"],
                       "error": c["error"], "iterations": c.get("iterations", [])}
                      for c in cases],
        "table": str(table),
        "summary": str(summary),
        "workers": n_workers,
        "wall_s": time.perf_counter() - t0,
    }


def _summary(out: Path, name: str, axes: tuple[str, ...], cases: list[dict[str, Any]]
             ) -> Path:
    from idhil.runtime.sweep.summary import write_summary

    return write_summary(out, name, axes, cases)


def write_json(path: Path, obj: Any) -> None:
    """A JSON file written beside, then moved into place."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=1), encoding="utf-8")
    os.replace(tmp, path)


def require_dask() -> None:
    """SweepError naming the extra where dask.distributed is not installed."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise SweepError(NO_DASK) from None


def _lost(task: CaseTask, error: str) -> dict[str, Any]:
    """The outcome of a case the engine could not run (e.g. its workers kept dying)."""
    value = {"index": task.index, "case": task.values, "folder": task.folder,
             "status": "failed", "error": error, "iterations": [], "summaries": [],
             "replays": None, "result": None, "worker": "", "wall_s": 0.0}
    if Path(task.folder).is_dir():
        write_json(Path(task.folder) / CASE_FILE, value)
    return value
