"""`idhil netcheck [CONFIG] --site NAME`: this machine's end of a network check on one link.

The link (`--link`, default `P_batt_des`, the case study's Internet link) names the two ends:
its sending site probes (`--seconds`, and `--emulate SPEC` / `--loss P` / `--seed S` to put an
emulated network on the probe path, e.g. to check the tool on a LAN), its receiving site
measures and writes `<out>/<link>.csv` (the `delay_ms` trace), `<link>.json` (the summary)
and `<link>.png` (the delay plot); both print the summary on stderr, and with `--json` as one
JSON object on stdout. The samples travel as a campaign's do, over the config's data plane
(`realtime.data_plane`): through the broker (`--broker`, else `realtime.broker`) on the
campaign's data topics, or peer to peer over UDP at `realtime.udp_hosts` / `udp_ports`.
The replies (pongs, the closing ack) come back on the link the other way between the two
sites (`P_batt` for `P_batt_des`).

Bad input (a site that is no end of the link, an option for the other end, a bad SPEC, an
unreachable broker, a peer that never answers) is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import secrets
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import aiomqtt
import numpy as np

from idhil.runtime.broker.client import broker_address, make_client
from idhil.runtime.broker.mosquitto import BrokerError
from idhil.runtime.config import schema as config_mod
from idhil.runtime.config.names import LINK_ROUTES, DataPlaneKind
from idhil.runtime.config.schema import Config
from idhil.runtime.config.toml import ConfigError
from idhil.runtime.links.data_plane import DataPlane
from idhil.runtime.links.mqtt_plane import MqttPlane
from idhil.runtime.links.udp_plane import UdpPlane
from idhil.runtime.realtime.netcheck.ends import (
    MeasureEnd,
    NetcheckError,
    ProbeEnd,
    ProbePlan,
    ProbeResult,
)
from idhil.runtime.realtime.netcheck.offset import asymmetry_caveat, offset_line
from idhil.runtime.realtime.netcheck.plot import plot_delays
from idhil.runtime.realtime.netcheck.trace import Measurement, table, write_trace
from idhil.runtime.realtime.netcheck.wire import Wire
from idhil.sim.network import NetworkPath, parse_delay, stream_id

DEFAULT_SECONDS = 60.0
PROBE_OPTIONS = ("seconds", "emulate", "loss", "seed", "clock_bound_ms")  # probing end only

T = TypeVar("T")


@dataclass(frozen=True)
class Ends:
    """One link's two ends and the link back between them, seen from `site`."""

    link: str
    back: str
    sender: str
    receiver: str
    site: str
    values: int  # how many values the link's sample carries (a probe is as long)

    @property
    def probing(self) -> bool:
        return self.site == self.sender

    @property
    def peer(self) -> str:
        return self.receiver if self.probing else self.sender

    @property
    def inbound(self) -> str:
        return self.back if self.probing else self.link


def resolve_ends(link: str, site: str) -> Ends:
    """The ends of `link` as `site` sees them; ConfigError naming what does not fit."""
    if link not in LINK_ROUTES:
        raise ConfigError(f"--link: no coupling link '{link}' (links: {', '.join(LINK_ROUTES)})")
    sender, values, receiver = LINK_ROUTES[link]
    if site not in (sender, receiver):
        raise ConfigError(f"--site: '{site}' is not an end of {link} ({sender} -> {receiver})")
    back = next((name for name, (s, _, r) in LINK_ROUTES.items()
                 if s == receiver and r == sender), None)
    if back is None:
        raise ConfigError(f"--link: {link} has no link back from {receiver} to {sender}")
    return Ends(link, back, sender, receiver, site, len(values))


# The longest a probe or a wait may last: a day (beyond is a typo: 1e12 s never ends).
MAX_DURATION_S = 86_400.0


def _duration_ok(s: float) -> bool:
    return 0.0 < s <= MAX_DURATION_S


def check_options(args: argparse.Namespace, ends: Ends) -> None:
    """Each end takes only its own options: a probing option at the measuring end (or --out
    at the probing one) would silently do nothing."""
    if not _duration_ok(args.wait):
        raise ConfigError(f"--wait: must be a positive number of seconds up to "
                          f"{MAX_DURATION_S:g}, got {args.wait:g}")
    bound = args.clock_bound_ms
    if args.clock == "system":
        if not ends.probing:
            raise ConfigError(f"--clock system: for the probing end ({ends.sender}), which "
                              "sends the clock's bound along with the run")
        if bound is None:
            raise ConfigError("--clock system needs --clock-bound-ms B: how far apart the lab "
                              "keeps the two clocks, in ms (chrony: `chronyc tracking`, PTP: "
                              "the servo's offset)")
        if not (0 < bound < 1e4 and math.isfinite(bound)):
            raise ConfigError(f"--clock-bound-ms: must be a positive number of ms below "
                              f"10000, got {bound:g}")
    elif bound is not None:
        raise ConfigError("--clock-bound-ms: only with --clock system")
    if ends.probing:
        if args.out is not None:
            raise ConfigError(f"--out: the {ends.receiver} end writes the trace; the "
                              f"{ends.sender} end writes nothing")
        if args.seconds is not None and not _duration_ok(args.seconds):
            raise ConfigError(f"--seconds: must be a positive number up to "
                              f"{MAX_DURATION_S:g}, got {args.seconds:g}")
        return
    given = [f"--{o.replace('_', '-')}" for o in PROBE_OPTIONS if getattr(args, o) is not None]
    if given:
        raise ConfigError(f"{', '.join(given)}: for the probing end ({ends.sender}); the "
                          f"{ends.receiver} end measures what it is sent")


def emulation(args: argparse.Namespace, cfg: Config, ends: Ends, steps: int
              ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Per-step emulated delay (ms) and loss for the probe path, drawn like a campaign's run 0
    (sim.network, seeded by --seed or run.seed and the link); (None, None) for none."""
    if args.emulate is None and args.loss is None:
        return None, None
    path = NetworkPath(parse_delay(args.emulate or "const:0"), loss=args.loss or 0.0)
    seed = cfg.run.seed if args.seed is None else args.seed
    return path.draw(steps, seed, 0, stream_id(ends.link))


def netcheck(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    ends = resolve_ends(args.link, args.site)
    check_options(args, ends)
    say = _stderr
    # A NetcheckError is a UserError: the command line prints it as one line, exit 2.
    if ends.probing:
        return _probe(args, cfg, ends, say)
    return _measure(args, cfg, ends, say)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


def _probe(args: argparse.Namespace, cfg: Config, ends: Ends, say: Callable[[str], None]) -> int:
    dt = cfg.run.dt_s
    seconds = DEFAULT_SECONDS if args.seconds is None else args.seconds
    steps = max(round(seconds / dt), 1)
    delay, lost = emulation(args, cfg, ends, steps)
    bound_ns = round(args.clock_bound_ms * 1e6) if args.clock == "system" else 0
    plan = ProbePlan(ends.link, ends.back, ends.receiver, steps, dt, delay, lost, args.wait,
                     clock_bound_ns=bound_ns)
    wire = Wire.of(cfg.campaign.name, ends.link, ends.values, secrets.randbits(32))
    where, result = _over_plane(args, cfg, ends,
                                lambda plane: ProbeEnd(plane, wire, plan, say).run())
    report = probe_report(ends, where, result, args, delay, lost)
    say(f"netcheck {ends.link} {ends.sender} -> {ends.receiver} over {where}: this end probed")
    say(probe_table(report))
    if args.json:
        print(json.dumps(report))
    return 0


def _measure(args: argparse.Namespace, cfg: Config, ends: Ends,
             say: Callable[[str], None]) -> int:
    out = Path(args.out) if args.out else Path(cfg.realtime.out) / "netcheck"
    out.mkdir(parents=True, exist_ok=True)  # a folder that cannot be written fails now
    wire = Wire.of(cfg.campaign.name, ends.link, ends.values)
    where, m = _over_plane(args, cfg, ends, lambda plane: MeasureEnd(
        plane, wire, ends.back, ends.sender, args.wait, say).run())
    summary = write_results(m, out, ends, where)
    say(f"netcheck {ends.link} {ends.sender} -> {ends.receiver} over {where}")
    say(table(summary))
    say(f"trace          {summary['trace']} (replay: idhil campaign {args.config or 'CONFIG'} "
        f"--delay-trace {summary['trace']})")
    say(f"summary        {out / (ends.link + '.json')}; plot {summary['plot'] or 'none'}")
    if args.json:
        print(json.dumps(summary))
    return 0


def write_results(m: Measurement, out: Path, ends: Ends, where: str) -> dict[str, Any]:
    """The trace CSV, the plot and the summary JSON in `out`, named by the link; the summary."""
    trace = write_trace(out / f"{ends.link}.csv", m.delay_ms)
    title = f"{ends.link}: {ends.sender} -> {ends.receiver} over {where}"
    plot = plot_delays(out / f"{ends.link}.png", m.delay_ms, m.dt_s, title)
    summary = {"link": ends.link, "from": ends.sender, "to": ends.receiver, "path": where,
               **m.summary(), "trace": str(trace), "plot": str(plot) if plot else None}
    (out / f"{ends.link}.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
    return summary


def probe_report(ends: Ends, where: str, r: ProbeResult, args: argparse.Namespace,
                 delay: np.ndarray | None, lost: np.ndarray | None) -> dict[str, Any]:
    """What the probing end knows: what it sent, how its network emulation and clock did,
    the offset it estimated, and what the measuring end reported back."""
    emulated = None
    if delay is not None and lost is not None:
        kept = delay[~lost]
        emulated = {"spec": args.emulate or "const:0", "loss": args.loss or 0.0,
                    "mean_ms": float(kept.mean()) if kept.size else None,
                    "std_ms": float(kept.std()) if kept.size else None,
                    "lost": int(lost.sum())}
    a = r.ack
    clock = {k: r.clock[k] for k in ("steps", "missed", "late_steps", "p99_us", "max_us")}
    return {
        "link": ends.link, "from": ends.sender, "to": ends.receiver, "path": where,
        "sent": r.end.sent, "dt_s": r.end.dt_ns / 1e9, "emulated": emulated,
        "release": r.release, "clock": clock,
        "clock_offset": r.end.offset.as_dict(),
        "measured": {"received": a.received, "lost": a.lost, "reordered": a.reordered,
                     "delay_mean_ms": _finite(a.mean_ms), "delay_p99_ms": _finite(a.p99_ms),
                     "delay_std_ms": _finite(a.std_ms)},
    }


def probe_table(rep: dict[str, Any]) -> str:
    m, e = rep["measured"], rep["emulated"]
    lines = [f"sent           {rep['sent']} samples at {rep['dt_s'] * 1e3:g} ms; clock late "
             f"steps {rep['clock']['late_steps']}, p99 {rep['clock']['p99_us']:.0f} us"]
    if e is not None:
        mean = math.nan if e["mean_ms"] is None else e["mean_ms"]
        lines.append(f"emulated       {e['spec']}, loss {e['loss']:g}: {e['lost']} dropped, "
                     f"mean of the rest {mean:.2f} ms")
    lines.append(f"clock offset   {offset_line(rep['clock_offset'])}")
    if m["received"]:
        lines.append(f"measured there {m['received']} arrived, {m['lost']} lost, "
                     f"{m['reordered']} reordered; delay mean {m['delay_mean_ms']:.2f} "
                     f"p99 {m['delay_p99_ms']:.2f} std {m['delay_std_ms']:.2f} ms"
                     + asymmetry_caveat(m["delay_mean_ms"], rep["clock_offset"]))
    else:
        lines.append(f"measured there no probe arrived ({m['lost']} lost)")
    return "\n".join(lines)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


# -- the data planes -----------------------------------------------------------------------


def _over_plane(args: argparse.Namespace, cfg: Config, ends: Ends,
                body: Callable[[DataPlane], Awaitable[T]]) -> tuple[str, T]:
    """Run `body` on this end's data plane: (a description of the path, its result)."""
    rt = cfg.realtime
    if rt.data_plane == DataPlaneKind.UDP:
        plane = UdpPlane(dict(rt.udp_ports), dict(rt.udp_hosts), inbound=[ends.inbound])
        a, b = (plane.address(s) for s in (ends.link, ends.back))
        where = f"UDP {a[0]}:{a[1]} (back {b[0]}:{b[1]})"
        return where, asyncio.run(_udp(plane, ends.inbound, body))
    broker = args.broker or rt.broker
    if not broker:
        raise ConfigError("no broker: give --broker mqtt://HOST:PORT or set realtime.broker "
                          "(or realtime.data_plane = \"udp\")")
    broker_address(broker)
    client_id = f"idhil-{cfg.campaign.name}-{ends.site}-netcheck-{time.time_ns()}"
    return broker, asyncio.run(_mqtt(broker, client_id, cfg, ends, body))


async def _udp(plane: UdpPlane, inbound: str, body: Callable[[DataPlane], Awaitable[T]]) -> T:
    try:
        await plane.open()
    except OSError as exc:
        host, port = plane.address(inbound)
        raise NetcheckError(f"cannot bind UDP {host}:{port} for {inbound} "
                            f"(realtime.udp_hosts / udp_ports): {exc.strerror}") from None
    try:
        return await body(plane)
    finally:
        await plane.close()


async def _mqtt(broker: str, client_id: str, cfg: Config, ends: Ends,
                body: Callable[[DataPlane], Awaitable[T]]) -> T:
    client = make_client(broker, client_id, cfg.realtime)
    try:
        async with client:
            plane = MqttPlane(cfg.campaign.name, [ends.inbound], lambda: client)
            for topic in plane.subscriptions():
                await client.subscribe(topic, qos=0)
            reader = asyncio.create_task(_read(client, plane))
            work = asyncio.create_task(body(plane))
            await asyncio.wait({reader, work}, return_when=asyncio.FIRST_COMPLETED)
            if not work.done():
                work.cancel()
                reader.result()  # what ended the session
                raise BrokerError(f"broker {broker} closed the session")
            reader.cancel()
            return work.result()
    except aiomqtt.MqttError as exc:
        raise BrokerError(f"broker {broker}: {exc}") from None


async def _read(client: aiomqtt.Client, plane: DataPlane) -> None:
    async for message in client.messages:
        arrival = time.time_ns()
        payload = message.payload if isinstance(message.payload, bytes) else b""
        plane.dispatch(message.topic, payload, arrival)
