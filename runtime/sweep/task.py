"""One case of a sweep on a worker: its campaign, from start or from its state, to the end.

The campaign runs as `idhil campaign` runs it, in its own folder (campaign.toml, state.json,
iter-NNN/, report.html). A folder whose state.json is there is resumed as `idhil campaign
--resume` does (from its last complete iteration, with the same figures); one without is
started afresh (a campaign killed before its first state.json left nothing to resume). When
the campaign and its replays are done, case.json is written last, atomically: a case whose
case.json says "ok" is complete. Whatever fails is that case's failure, in one line; it is
returned, not raised, so that the other cases go on and the engine retries only what a
lost worker did.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import shutil
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from idhil.runtime.config import schema as config_mod
from idhil.runtime.config.schema import Config

if TYPE_CHECKING:  # the campaign stack loads on the workers, not in the sweep's client
    from idhil.runtime.campaign.campaign import Campaign
    from idhil.runtime.campaign.summary import IterationSummary

CASE_FILE = "case.json"


@dataclass(frozen=True)
class CaseTask:
    """What a worker needs to run one case.

    Attributes:
        index: the case's place in the sweep.
        values: its axis values, by dotted key.
        cfg: its whole config.
        folder: its campaign folder (absolute; on a cluster, a path every worker sees).
        iterations: [runs] learning iterations after run 0.
        replays: [runs] runs of the last feedforward after the campaign (0: none).
        report: write the campaign's report.html, as `idhil campaign` does.
    """

    index: int
    values: dict[str, Any]
    cfg: Config
    folder: str
    iterations: int
    replays: int = 0
    report: bool = True


def run_case(task: CaseTask) -> dict[str, Any]:
    """Run one case to its end; its case.json (status "ok" or "failed", error, the
    campaign's result and per-iteration summaries, replays, wall time, worker).

    A case runs at most once at a time: its task holds .locks/<folder> while it runs (a task
    of a sweep resumed while the first one's worker still runs it waits for it, then finds
    it complete); the kernel releases the lock of a process that dies."""
    root = Path(task.folder)
    locks = root.parent / ".locks"
    locks.mkdir(parents=True, exist_ok=True)
    with open(locks / root.name, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = completed(root)
        if done is not None:
            return done
        return _run(task, root)


def _run(task: CaseTask, root: Path) -> dict[str, Any]:
    from idhil.runtime.campaign.campaign import write_json
    from idhil.runtime.sweep.engine import current_worker

    worker = current_worker()
    t0 = time.perf_counter()
    out: dict[str, Any] = {"index": task.index, "case": task.values, "folder": str(root),
                           "status": "ok", "error": "", "iterations": [], "summaries": [],
                           "replays": None, "result": None, "worker": worker}
    camp = None
    try:
        camp = open_campaign(task.cfg, root)
        camp.run(task.iterations)
        if task.replays:
            from idhil.runtime.sweep.replays import replay_summary

            out["replays"] = replay_summary(camp, task.replays)
        if task.report:
            from idhil.runtime.campaign.report import write_report

            write_report(root)
        result = camp.result()
        out["result"] = {k: v for k, v in result.items() if k != "iterations"}
        out["iterations"] = result["iterations"]
        out["summaries"] = [_row_keys(s) for s in camp.summaries]
    except Exception as exc:  # a case's failure, whatever it is, is that case's only
        out["status"] = "failed"
        out["error"] = one_line(exc)
    finally:
        if camp is not None:  # its writer's thread ends here, not when the worker does
            with contextlib.suppress(Exception):  # a failed write failed the run already
                camp.writer.close()
    out["wall_s"] = time.perf_counter() - t0
    if root.is_dir():
        write_json(root / CASE_FILE, out)
    return out


def open_campaign(cfg: Config, root: Path) -> Campaign:
    """The case's campaign: resumed from root's state.json, or created in root. The config
    goes through TOML first, so the campaign runs exactly what `idhil campaign` on its
    campaign.toml runs."""
    from idhil.runtime.campaign.campaign import Campaign

    if (root / "state.json").is_file():
        return Campaign.resume(root)
    if root.exists():
        shutil.rmtree(root)  # a start killed before its first state: nothing to keep
    frozen = config_mod.parse(tomllib.loads(config_mod.dumps(cfg)), f"{root}/campaign.toml")
    return Campaign.create(frozen, root)


def completed(root: Path) -> dict[str, Any] | None:
    """The case.json of a case that completed ("ok"), else None."""
    try:
        data = json.loads((root / CASE_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("status") == "ok" else None


def _row_keys(s: IterationSummary) -> dict[str, Any]:
    """What the table holds of an iteration's summary."""
    keys = ("index", "aborted", "reason", "E", "E_ratio", "E_ratio_internet", "floor_ratio",
            "reference_rms", "wall_s", "simulated_s")
    d = s.to_dict()
    return {k: d.get(k) for k in keys}


def one_line(exc: BaseException) -> str:
    """An exception as one line: its type where its message does not say what it is."""
    text = " ".join(str(exc).split())
    if isinstance(exc, OSError) and getattr(exc, "filename", None):
        return f"{exc.filename}: {exc.strerror}"
    return text if text and not isinstance(exc, (KeyError, AssertionError)) else \
        f"{type(exc).__name__}: {text}"
