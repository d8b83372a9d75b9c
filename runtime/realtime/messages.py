"""The control plane's messages, checked against their schemas before anything acts on them.

Every JSON message a site or the coordinator reads is parsed here: a payload that is not a
JSON object, lacks a field, has a field of the wrong type, or is too large raises
`MessageError` with a short reason key (for the drop counter) and one line naming the field.
Nothing else a peer sends can raise: a message is acted on only once it has been parsed.

    control  {"cmd": "ping", "id": int, "t1": int, "site"?: str}
             {"cmd": "arm", "campaign": str, "iteration": int,
              "offsets_ns": {site: int}, "config_toml": str, "packages": {site: str}}
             {"cmd": "start", "iteration": int, "start_at_ns": int}  once every site is
                                                       armed (the readiness barrier)
             {"cmd": "abort", "iteration": int, "reason"?: str}
             {"cmd": "offsets", "iteration": int, "offsets_ns": {site: int}}  re-estimated
                                                       during run `iteration` (clock drift)
             {"cmd": "shutdown"}
    estop    {"by": str, "reason"?: str, "t_ns"?: int, "id"?: str}  on estop/<principal>,
                                                       retained (the latch lives on the
                                                       broker): the topic says who raised it,
                                                       `by` is for the log, `id` names the
                                                       press; "" (empty) = a latch removed
    clear    {"by": str, "press": str}                 an operator clears the latched press
                                                       `press` (its id)
    lease    {"session": str, "host": str, "pid": int, "since_ns": int, "renewed_ns": int}
                                                       retained: the coordinator holding the
                                                       campaign; "" (empty) = nobody
    status   {"site": str, "state": str, ...}           retained; "" (empty) = gone
    pong     {"id": int, "t1": int, "t2": int, "t3": int}
    progress {"site": str, "iteration": int, "k": int, "steps": int, "late_steps": int,
              "missed": int, "links": {signal: {"received": int, "lost": int}}}
                                                       about once a second during a run

A clock offset must be physical: at most MAX_CLOCK_OFFSET_S either way (`offsets_map`), and
a re-estimate during a run may move it by at most MAX_OFFSET_CHANGE_S (the site checks that,
`offsets_change`); anything beyond is refused and counted, and the offsets in force stay.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from idhil.bridges.errors import IdhilError

MAX_CONTROL_BYTES = 4 << 20  # an arm command carries the config (~10 kB); far more is not one
MAX_SMALL_BYTES = 64 << 10
# A lab PC further off than this has no time service at all: fix it before a run.
MAX_CLOCK_OFFSET_S = 600.0
# Between two estimates RESYNC_S (10 s) apart a clock drifts 1 ms at 100 ppm and the estimate
# moves by at most about half the round trip (tens of ms over the Internet); a larger jump is
# no clock.
MAX_OFFSET_CHANGE_S = 0.1
STATES = ("ready", "armed", "running", "done", "aborted", "refused", "error", "estopped",
          "gone")


class MessageError(IdhilError, ValueError):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Ping:
    id: int
    t1: int
    site: str | None


@dataclass(frozen=True)
class Abort:
    iteration: int
    reason: str


@dataclass(frozen=True)
class Offsets:
    iteration: int
    offsets_ns: dict[str, int]  # each site's clock minus the coordinator's


@dataclass(frozen=True)
class Start:
    iteration: int
    start_at_ns: int  # coordinator's wall clock


@dataclass(frozen=True)
class Clear:
    by: str
    press: str  # the id of the press it answers


@dataclass(frozen=True)
class Estop:
    principal: str  # from the topic, which the broker lets only that principal write
    by: str
    reason: str
    t_ns: int
    id: str = ""  # the press; a press without one (an older idhil) is named by topic and time

    @property
    def press(self) -> str:
        return self.id or f"{self.principal}:{self.t_ns}"


@dataclass(frozen=True)
class Lease:
    session: str  # the coordinator's session id (random, one per process)
    host: str
    pid: int
    since_ns: int  # when it claimed the campaign (its wall clock)
    renewed_ns: int

    def holder(self) -> str:
        """Who holds it, for the one line a second coordinator exits with."""
        return f"coordinator session {self.session} on {self.host} (pid {self.pid})"

    def wins_over(self, other: Lease) -> bool:
        """Of two claims made at once, the earlier one holds (ties: the smaller session)."""
        return (self.since_ns, self.session) < (other.since_ns, other.session)


@dataclass(frozen=True)
class LinkProgress:
    received: int
    lost: int


@dataclass(frozen=True)
class Progress:
    site: str
    iteration: int
    k: int  # the step under way (-1: none yet)
    steps: int
    late_steps: int
    missed: int
    links: dict[str, LinkProgress]


@dataclass(frozen=True)
class Pong:
    id: int
    t1: int
    t2: int
    t3: int


def json_object(payload: bytes | str, limit: int = MAX_SMALL_BYTES) -> dict[str, Any]:
    if len(payload) > limit:
        raise MessageError("size", f"{len(payload)} bytes (at most {limit})")
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise MessageError("json", f"not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise MessageError("shape", f"a JSON {type(obj).__name__}, not an object")
    return obj


def field(obj: dict[str, Any], name: str, kind: type, default: Any = ...) -> Any:
    """obj[name], checked to be of `kind` (int excludes bool); `default` if absent and given."""
    if name not in obj:
        if default is ...:
            raise MessageError("field", f"'{name}' is missing")
        return default
    v = obj[name]
    ok = isinstance(v, kind) and not (kind is int and isinstance(v, bool))
    if kind is float:
        ok = isinstance(v, int | float) and not isinstance(v, bool)
    if not ok:
        raise MessageError("field", f"'{name}' is {type(v).__name__}, not {kind.__name__}")
    return v


def mapping(obj: dict[str, Any], name: str, value_kind: type) -> dict[str, Any]:
    d = field(obj, name, dict)
    for k, v in d.items():
        if not isinstance(v, value_kind) or (value_kind is int and isinstance(v, bool)):
            raise MessageError("field", f"'{name}.{k}' is {type(v).__name__}, "
                               f"not {value_kind.__name__}")
    return d


def control(payload: bytes | str) -> tuple[str, dict[str, Any]]:
    """(command, the checked object) of a control message; an arm's fields are checked by
    run_plan.ArmCommand.from_message."""
    obj = json_object(payload, MAX_CONTROL_BYTES)
    cmd = field(obj, "cmd", str)
    if cmd not in ("ping", "arm", "start", "abort", "offsets", "shutdown"):
        raise MessageError("cmd", f"unknown command '{cmd[:40]}'")
    return cmd, obj


def ping(obj: dict[str, Any]) -> Ping:
    site = obj.get("site")
    if site is not None and not isinstance(site, str):
        raise MessageError("field", "'site' is not a string")
    return Ping(field(obj, "id", int), field(obj, "t1", int), site)


def abort(obj: dict[str, Any]) -> Abort:
    return Abort(field(obj, "iteration", int), str(field(obj, "reason", str, "abort command")))


def offsets(obj: dict[str, Any]) -> Offsets:
    return Offsets(field(obj, "iteration", int), offsets_map(obj))


def offsets_map(obj: dict[str, Any]) -> dict[str, int]:
    """obj["offsets_ns"]: site -> clock offset (ns), each within MAX_CLOCK_OFFSET_S."""
    d = mapping(obj, "offsets_ns", int)
    bound = int(MAX_CLOCK_OFFSET_S * 1e9)
    for site, v in d.items():
        if abs(v) > bound:
            raise MessageError("offset_range", f"'offsets_ns.{site[:40]}' is {v:.3g} ns, "
                               f"beyond +-{MAX_CLOCK_OFFSET_S:g} s")
    return d


def offsets_change(held: dict[str, int], update: dict[str, int]) -> None:
    """Raise MessageError if `update` moves an offset in force by more than
    MAX_OFFSET_CHANGE_S (a re-estimate during a run)."""
    bound = int(MAX_OFFSET_CHANGE_S * 1e9)
    for site, v in update.items():
        if site in held and abs(v - held[site]) > bound:
            raise MessageError("offset_jump", f"'offsets_ns.{site[:40]}' moves by "
                               f"{(v - held[site]) / 1e6:.3g} ms, beyond "
                               f"+-{MAX_OFFSET_CHANGE_S * 1e3:g} ms")


def start(obj: dict[str, Any]) -> Start:
    t = field(obj, "start_at_ns", int)
    if t <= 0:
        raise MessageError("field", "'start_at_ns' must be a positive instant")
    return Start(field(obj, "iteration", int), t)


def clear(payload: bytes | str) -> Clear:
    obj = json_object(payload)
    return Clear(field(obj, "by", str)[:200], field(obj, "press", str)[:100])


def estop(payload: bytes | str, principal: str) -> Estop:
    obj = json_object(payload)
    return Estop(principal, field(obj, "by", str)[:200], field(obj, "reason", str, "")[:500],
                 field(obj, "t_ns", int, 0), field(obj, "id", str, "")[:100])


def lease(payload: bytes | str) -> Lease | None:
    """The retained claim on a campaign; None when nobody holds it (an empty payload)."""
    if not payload:
        return None
    obj = json_object(payload)
    return Lease(field(obj, "session", str)[:100], field(obj, "host", str)[:200],
                 field(obj, "pid", int), field(obj, "since_ns", int),
                 field(obj, "renewed_ns", int))


def status(payload: bytes | str) -> dict[str, Any]:
    """A site's retained status; an empty payload (a cleared retained message) is 'gone'."""
    if not payload:
        return {"state": "gone"}
    obj = json_object(payload)
    state = field(obj, "state", str)
    if state not in STATES:
        raise MessageError("state", f"unknown state '{state[:40]}'")
    field(obj, "site", str)
    return obj


def pong(payload: bytes | str) -> Pong:
    obj = json_object(payload)
    return Pong(*(field(obj, k, int) for k in ("id", "t1", "t2", "t3")))


def progress(payload: bytes | str) -> Progress:
    """A site's progress during a run; counts must not be negative."""
    obj = json_object(payload)
    counts = {name: field(obj, name, int) for name in ("iteration", "steps", "late_steps",
                                                         "missed")}
    k = field(obj, "k", int)
    links = {}
    for sig, link in field(obj, "links", dict).items():
        if not isinstance(link, dict):
            raise MessageError("field", f"'links.{sig[:40]}' is {type(link).__name__}, not dict")
        links[sig[:40]] = LinkProgress(field(link, "received", int), field(link, "lost", int))
    numbers = [*counts.values()] + [n for ln in links.values() for n in (ln.received, ln.lost)]
    if k < -1 or any(n < 0 for n in numbers):
        raise MessageError("field", "a negative count")
    return Progress(field(obj, "site", str)[:40], k=k, links=links, **counts)
