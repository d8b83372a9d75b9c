"""What the `idhil` subcommands do, once their arguments are parsed."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from idhil.runtime.config import schema as config_mod
from idhil.runtime.config.schema import Config

if TYPE_CHECKING:  # the campaign stack (scipy, matplotlib) loads only for the commands using it
    from idhil.runtime.campaign.campaign import Campaign


def required_broker(args: argparse.Namespace, cfg: Config) -> str:
    """The broker URL from --broker or realtime.broker; ConfigError when neither gives one."""
    broker = args.broker or cfg.realtime.broker
    if not broker:
        from idhil.runtime.config.toml import ConfigError

        raise ConfigError("no broker: give --broker mqtt://HOST:PORT or set realtime.broker")
    from idhil.runtime.config.broker_url import broker_address

    broker_address(broker)  # ConfigError (exit 2) for a URL that names no broker
    return broker


def fresh_folder(out: Path, name: str) -> Path:
    """<out>/<name>, or <out>/<name>-2, -3, ... if that one already holds something."""
    root = out / name
    n = 2
    while root.exists() and any(root.iterdir()):
        root = out / f"{name}-{n}"
        n += 1
    return root


def run_campaign(camp: Campaign, iterations: int, as_json: bool) -> int:
    from idhil.runtime.campaign.live_table import LiveTable

    t0 = time.perf_counter()
    print(f"campaign {camp.root}", file=sys.stderr)
    table = LiveTable(tuple(camp.learners))
    camp.run(iterations, table)
    from idhil.runtime.campaign import outcome
    from idhil.runtime.campaign.report import write_report

    base = outcome.uncompensated(camp)  # one more run: the yardstick of the closing lines
    outcome.save(camp.root, base)
    camp.writer.flush()
    report = write_report(camp.root)
    result = camp.result()
    result["uncompensated"] = base
    result["wall_total_s"] = time.perf_counter() - t0
    for line in outcome.closing_lines(base, result):
        print(line, file=sys.stderr)
    print(f"report: {report}", file=sys.stderr)
    camp.writer.flush()
    print(f"records: {camp.root} ({folder_mb(camp.root):.0f} MB)", file=sys.stderr)
    if as_json:
        print(json.dumps(result))
    return 0


def folder_mb(root: Path) -> float:
    """What a campaign folder holds on disk, MB (1e6 bytes)."""
    return sum(f.stat().st_size for f in root.rglob("*") if f.is_file()) / 1e6


def demo(iterations: int, out: Path, as_json: bool) -> int:
    from idhil.runtime.campaign.campaign import Campaign

    cfg = config_mod.default()
    root = fresh_folder(out, "demo")
    return run_campaign(Campaign.create(cfg, root), iterations, as_json)


ESTOP_TIMEOUT_S = 5.0  # an e-stop that has not reached the broker by then must say so

# What a resumed campaign keeps from its own campaign.toml, whatever the command line says.
RESUME_FIXED = ("seed", "cycle", "window", "delay", "delay_trace", "loss", "law", "out")


def campaign(args: argparse.Namespace) -> int:
    from idhil.runtime.campaign.campaign import Campaign, CampaignError

    if args.resume:
        ignored = [f"--{k.replace('_', '-')}" for k in RESUME_FIXED
                   if getattr(args, k, None) is not None] + (["CONFIG"] if args.config else [])
        if ignored:
            raise CampaignError(
                f"--resume continues {args.resume} as it was configured; {', '.join(ignored)} "
                "cannot change it (start a new campaign instead)")
        camp = Campaign.resume(Path(args.resume))
        n = args.iterations if args.iterations is not None else camp.cfg.campaign.iterations
        if args.realtime:
            return run_realtime_campaign(camp, n, args)
        return run_campaign(camp, n, args.json)
    cfg: Config = config_mod.load(args.config)
    cfg = config_mod.with_overrides(
        cfg, seed=args.seed, cycle=args.cycle, window=args.window, delay=args.delay,
        delay_trace=args.delay_trace, loss=args.loss, law=args.law,
        iterations=args.iterations, out=args.out,
    )
    if args.realtime:
        broker = args.broker or cfg.realtime.broker
        if broker:
            # Remote sites know the campaign by its configured name: use it as is.
            root = Path(cfg.campaign.out) / cfg.campaign.name
        else:
            root = fresh_folder(Path(cfg.campaign.out), cfg.campaign.name)
            cfg = replace(cfg, campaign=replace(cfg.campaign, name=root.name))
        return run_realtime_campaign(Campaign.create(cfg, root), cfg.campaign.iterations, args)
    root = fresh_folder(Path(cfg.campaign.out), cfg.campaign.name)
    return run_campaign(Campaign.create(cfg, root), cfg.campaign.iterations, args.json)


def run_realtime_campaign(camp: Campaign, iterations: int, args: argparse.Namespace) -> int:
    import asyncio

    from idhil.runtime.campaign.live_table import LiveTable
    from idhil.runtime.campaign.report import write_report
    from idhil.runtime.realtime.coordinator import run_realtime

    t0 = time.perf_counter()
    broker = args.broker or camp.cfg.realtime.broker or None
    live = getattr(args, "live", None)
    if live is not None:
        from idhil.runtime.config.names import SITES
        from idhil.runtime.config.toml import ConfigError

        if broker:
            raise ConfigError("--live serves the sites this command starts; with a broker, "
                              "each site's realtime.live_ports (or idhil run --live) decides")
        if live + len(SITES) - 1 > 65535:
            raise ConfigError(f"--live {live}: the sites need {len(SITES)} ports from it")
    print(f"real-time campaign {camp.root} ({'broker ' + broker if broker else 'local sites'})",
          file=sys.stderr)
    table = LiveTable(tuple(camp.learners))
    asyncio.run(run_realtime(camp, broker, args.auto, iterations, table, live_port=live))
    report = write_report(camp.root)
    result = camp.result()
    result["wall_total_s"] = time.perf_counter() - t0
    print(f"report: {report}", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    return 0


def run_site(args: argparse.Namespace) -> int:
    from idhil.runtime.realtime.site_process import main

    cfg = config_mod.load(args.config)
    broker = required_broker(args, cfg)
    if args.live is not None:
        ports = {**cfg.realtime.live_ports, args.site: args.live}
        cfg = replace(cfg, realtime=replace(cfg.realtime, live_ports=ports))
    return main(cfg, args.site, broker, Path(args.out or cfg.realtime.out))


def standin(args: argparse.Namespace) -> int:
    from idhil.sim.rig import IDEAL, RigParams
    from idhil.sim.standins.cycler_device import CyclerDeviceConfig
    from idhil.sim.standins.dyno_device import DynoDeviceConfig
    from idhil.sim.standins.serve import StandinOptions, run_standin

    rig = IDEAL if args.ideal else RigParams()
    options = StandinOptions(log_path=args.log, dyno=DynoDeviceConfig(rig=rig, seed=args.seed),
                             cycler=CyclerDeviceConfig(rig=rig, seed=args.seed))
    return run_standin(args.kind, args.listen, options)


def report(folder: Path) -> int:
    from idhil.runtime.campaign.report import write_report

    print(write_report(folder))
    return 0


def estop(args: argparse.Namespace) -> int:
    """Publish an emergency stop on the campaign's e-stop topic (QoS 1), or, with --clear,
    clear a latched one (a control command only the operator may publish)."""
    import asyncio
    import socket as _socket

    from idhil.runtime.broker import topics
    from idhil.runtime.broker.client import diagnose, make_client, tls_handshake
    from idhil.runtime.config.broker_url import broker_address

    cfg = config_mod.load(args.config)
    broker = required_broker(args, cfg)
    campaign = args.campaign or cfg.campaign.name
    by = f"{cfg.realtime.username or 'operator'}@{_socket.gethostname()}"
    if args.clear:
        topic, msg = topics.clear(campaign), json.dumps({"by": by})
    else:
        # The topic names who raises it: the e-stop button's own principal on a secured broker
        # (the ACL lets it write only its own), the operator on a private one.
        topic = topics.estop(campaign, cfg.realtime.username or "operator")
        msg = json.dumps({"by": by, "reason": args.reason, "t_ns": time.time_ns()})

    async def send() -> str:
        try:
            if broker_address(broker)[2]:
                # A refused certificate shows at once in a bare handshake; paho would wait
                # for a CONNACK that never comes (broker.client.diagnose).
                await tls_handshake(broker, cfg.realtime, ESTOP_TIMEOUT_S)
            async with asyncio.timeout(ESTOP_TIMEOUT_S), make_client(
                    broker, f"idhil-estop-{time.time_ns()}", cfg.realtime) as c:
                await c.publish(topic, msg, qos=1)
        except ConnectionError as exc:
            return str(exc)
        except Exception as exc:  # whatever failed, the operator must read why in one line
            return await diagnose(broker, cfg.realtime, exc)
        return ""

    failed = asyncio.run(send())
    if failed:
        from idhil.runtime.broker.mosquitto import BrokerError

        raise BrokerError(f"the emergency stop did not reach the broker at {broker}: {failed}")
    what = "emergency stop cleared" if args.clear else "emergency stop sent"
    print(f"{what} for campaign {campaign}", file=sys.stderr)
    return 0


def export(args: argparse.Namespace) -> int:
    from idhil.runtime.campaign.export import export_campaign

    out = Path(args.out) if args.out else None
    for path in export_campaign(Path(args.dir), args.format, out, args.iteration, args.time,
                                args.window):
        print(path)
    return 0
