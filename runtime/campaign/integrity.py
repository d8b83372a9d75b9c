"""A campaign folder that was corrupted or tampered with is refused, not learned from.

state.json says which iteration comes next and carries the E history; resuming also reads
the frozen config, the newest learner state and the last complete run's record. Each time
state.json is written it is sealed: it lists those files with their SHA-256 (its
`manifest`) and carries the SHA-256 of its own content (`sha256`, over the canonical JSON of
everything else). Reading a campaign back (`--resume`, `idhil report`) checks the seal and
every file in the manifest, and the learned trajectories against what is physically
possible, and refuses with one line naming the file otherwise.

A digest catches corruption (a disk, a truncated copy) and an edit by hand; it is not a
signature: whoever may write the folder may also reseal it, so the folder's permissions stay
what guards it.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from idhil.bridges.errors import UserError


class IntegrityError(UserError, ValueError):
    """A campaign file that does not match its seal; the message names the file."""


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _canonical(state: Mapping[str, Any]) -> bytes:
    body = {k: v for k, v in state.items() if k != "sha256"}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), default=_plain).encode()


def _plain(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"cannot serialise {type(o).__name__}")


def seal(state: dict[str, Any], root: Path, files: Iterable[str]) -> dict[str, Any]:
    """`state` with the manifest of `files` (paths relative to root that exist) and its own
    digest."""
    out = dict(state)
    out["manifest"] = {f: file_digest(root / f) for f in files if (root / f).is_file()}
    # JSON turns NaN and infinities into tokens a strict reader refuses; none belong here.
    out["sha256"] = hashlib.sha256(_canonical(out)).hexdigest()
    return out


def write_sealed(path: Path, state: dict[str, Any], files: Iterable[str]) -> None:
    """Seal and write state.json atomically (the writer thread calls this last)."""
    sealed = seal(state, path.parent, files)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(sealed, indent=1, default=_plain), encoding="utf-8")
    os.replace(tmp, path)


def read_sealed(path: Path) -> dict[str, Any]:
    """state.json, checked against its seal and its manifest's files; IntegrityError else."""
    try:
        state = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise IntegrityError(f"{path} cannot be read: {exc}") from None
    if not isinstance(state, dict):
        raise IntegrityError(f"{path} is not a campaign state (not a JSON object)")
    if "sha256" not in state or not isinstance(state.get("manifest"), dict):
        raise IntegrityError(f"{path} carries no seal: written by an older idhil or edited")
    if hashlib.sha256(_canonical(state)).hexdigest() != state["sha256"]:
        raise IntegrityError(f"{path} does not match its seal: it was changed after it was "
                             "written")
    for rel, digest in state["manifest"].items():
        f = path.parent / rel
        if not f.is_file():
            raise IntegrityError(f"{f} is missing (state.json lists it)")
        if file_digest(f) != digest:
            raise IntegrityError(f"{f} does not match the digest state.json holds for it: it "
                                 "was changed or corrupted")
    return state


TRAJECTORIES = ("c_hat", "w", "u", "innovation", "prev_sender")  # per-step arrays kept


def check_learned(
    arrays: Mapping[str, np.ndarray], steps: int, bound: float, where: str,
) -> None:
    """Learned trajectories that can be applied: finite, one value per step, and no larger
    than `bound` (a few times the signal's physical range: a correction beyond it is no
    correction but a corrupted file)."""
    for key, a in arrays.items():
        if key.split("/")[-1] not in TRAJECTORIES:
            continue
        if a.ndim != 1 or a.size != steps:
            raise IntegrityError(f"{where}: {key} has shape {a.shape} for a {steps}-step run")
        if a.dtype.kind != "f" or not np.all(np.isfinite(a)):
            raise IntegrityError(f"{where}: {key} holds values that are not finite numbers")
        peak = float(np.max(np.abs(a))) if a.size else 0.0
        if peak > bound:
            raise IntegrityError(f"{where}: {key} reaches {peak:.4g}, beyond any plausible "
                                 f"value ({bound:.4g})")
