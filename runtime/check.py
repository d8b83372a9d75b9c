"""`idhil check CONFIG [--probe]`: is this config usable, and (probing) can every part of
it be reached, and is each rig the device the config expects (its identity answer against
`sites.battery.cycler_idn`, `sites.engine.dyno_version`)? Problems are one line naming the
key; nothing touches a rig beyond asking it who it is and, for the test bed, its state."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from idhil.runtime.config import schema as config_mod
from idhil.runtime.config.schema import Config
from idhil.runtime.config.toml import ConfigError
from idhil.runtime.rig.identity import identity_problem
from idhil.runtime.sites.case_study import build


@dataclass(frozen=True)
class Finding:
    key: str
    ok: bool
    detail: str
    note: bool = False  # usable, but not as the config asks (said, not refused)


def check(path: str | None, probe: bool) -> list[Finding]:
    cfg = config_mod.load(path)  # raises ConfigError naming the key
    case = build(cfg)  # the cycle and window must make sense too
    found = [Finding("config", True, f"valid: {case.steps} steps of {cfg.run.dt_s:g} s, "
                     f"{len(cfg.ilc.signals)} learned signal(s), law {cfg.ilc.law}")]
    found += [Finding(key, True, detail) for key, detail in case.probe()]  # an FMU's step
    found += [Finding(key, True, detail, note=True) for key, detail in case.predictor_notes()]
    if probe:
        found += asyncio.run(_probe(cfg))
    return found


async def _probe(cfg: Config) -> list[Finding]:
    out = []
    rt = cfg.realtime
    if rt.broker:
        out.append(await _probe_broker(cfg))
    eng = cfg.sites.engine
    if eng.dyno_ak or eng.dyno_can:
        out.append(await _probe_dyno(cfg))
    if cfg.sites.battery.cycler:
        out.append(await _probe_cycler(cfg))
    if not out:
        out.append(Finding("probe", True, "nothing to reach: no broker and no rig configured"))
    return out


async def _probe_broker(cfg: Config) -> Finding:
    """A TLS broker: the handshake with our certificate, no CONNECT (that would take over the
    session of a site running with the same certificate). A plain one: a CONNECT under a
    client id of its own."""
    import time

    from idhil.runtime.broker.client import make_client, tls_handshake, why_not_connected
    from idhil.runtime.config.broker_url import broker_address

    url = cfg.realtime.broker
    try:
        if broker_address(url)[2]:
            seen = await tls_handshake(url, cfg.realtime)
            return Finding("realtime.broker", True, f"{url} trusts our certificate ({seen})")
        async with asyncio.timeout(5.0), make_client(url, f"idhil-check-{time.time_ns()}",
                                                       cfg.realtime):
            return Finding("realtime.broker", True, f"{url} accepts us")
    except ConnectionError as exc:
        return Finding("realtime.broker", False, f"{url}: {exc}")
    except Exception as exc:  # any failure is a finding, named, not a traceback
        return Finding("realtime.broker", False, f"{url}: {why_not_connected(exc)}")


async def _probe_dyno(cfg: Config) -> Finding:
    from idhil.bridges.devices.dyno import Dyno, DynoConfig

    rig = cfg.sites.engine
    dyno = Dyno(DynoConfig(rig.dyno_ak, rig.dyno_can))
    try:
        await dyno.connect()
        version = await dyno.version()
        problem = identity_problem(rig.dyno_version, version, f"test bed at {rig.dyno_ak}")
        if problem is not None:
            return Finding("sites.engine.dyno_version", False, problem)
        status = await dyno.status()
        return Finding("sites.engine", True, f"dyno answers: {version}, {status}")
    except Exception as exc:
        return Finding("sites.engine", False, _why(exc))
    finally:
        await dyno.close(safe=False)


async def _probe_cycler(cfg: Config) -> Finding:
    from idhil.bridges.devices.cycler import Cycler, CyclerConfig

    bat = cfg.sites.battery
    cycler = Cycler(CyclerConfig(bat.cycler))
    try:
        await cycler.connect()
        ident = await cycler.identify()
        problem = identity_problem(bat.cycler_idn, ident, f"cycler at {bat.cycler}")
        if problem is not None:
            return Finding("sites.battery.cycler_idn", False, problem)
        return Finding("sites.battery.cycler", True,
                       f"cycler answers: {ident or 'no identity over CAN'}")
    except Exception as exc:
        return Finding("sites.battery.cycler", False, _why(exc))
    finally:
        await cycler.close(safe=False)


def _why(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) < 300 else text[:297] + "..."


def main(path: str | None, probe: bool) -> int:
    findings = check(path, probe)
    for f in findings:
        print(f"{'FAIL' if not f.ok else 'note' if f.note else 'ok'}  {f.key}: {f.detail}")
    bad = [f for f in findings if not f.ok]
    if bad:
        raise ConfigError(f"{bad[0].key}: {bad[0].detail}")
    return 0
