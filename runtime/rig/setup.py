"""Opening a rig site's device from config: driver, readiness sequence, supervisor.

Readying a device for a run: it must be the device the config names (its identity), the
site takes remote control and holds it for the run (the device refuses another controller
meanwhile), and sets the device's own communication watchdog where the protocol has one,
verified by reading it back (`dyno_watchdog_s`, `cycler_watchdog_s`; 0 leaves it as it is).

Readying stops at an e-stop: right before each step that switches something on (the dyno's
start, the cycler's output) it asks `may_energize`, and if that says no, nothing is switched
on: the link is closed and `ReadyingStopped` raised.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from idhil.runtime.config.schema import Config
from idhil.runtime.rig.adapter import DeviceAdapter
from idhil.runtime.rig.identity import require_identity
from idhil.runtime.rig.safety import SetpointLimit, Supervisor, Watchdog
from idhil.sim.engine import RPM

DEVICE_TIMEOUT_S = 0.25  # an exchange unanswered this long: the device has stopped answering
log = logging.getLogger(__name__)


class ReadyingStopped(Exception):
    """Readying was stopped before anything was switched on (an e-stop, a signal)."""


def _energize_gate(may_energize: Callable[[], bool] | None, what: str) -> None:
    if may_energize is not None and not may_energize():
        raise ReadyingStopped(f"stopped before {what}")


def watchdog(cfg: Config) -> Watchdog:
    s = cfg.safety
    return Watchdog(s.stale_s, s.hold_s, s.ramp_s, s.heartbeat_s)


def dyno_supervisor(cfg: Config) -> Supervisor:
    s, idle = cfg.safety, cfg.engine.idle_rpm * RPM
    limits = (
        SetpointLimit("w_set", idle, s.dyno_max_speed_rad_s, s.dyno_max_accel_rad_s2, idle),
        SetpointLimit("T_cmd", 0.0, s.dyno_max_torque_nm, s.dyno_max_torque_rate_nm_s, 0.0),
    )

    def plausible(reading: tuple[float, ...]) -> str:
        w, t = reading
        if w > 1.1 * s.dyno_max_speed_rad_s:
            return f"shaft speed {w / RPM:.0f} rpm above the limit"
        if w < 300 * RPM and t > 100.0:
            return f"torque {t:.0f} N m at {w / RPM:.0f} rpm"
        return ""

    return Supervisor("dyno", limits, cfg.run.dt_s, watchdog(cfg), plausible)


def cycler_supervisor(cfg: Config) -> Supervisor:
    s = cfg.safety
    lo = max(s.cell_i_min_a, -cfg.battery.cycler_i_max_a)
    hi = min(s.cell_i_max_a, cfg.battery.cycler_i_max_a)
    limits = (SetpointLimit("I_cell_cmd", lo, hi, s.cell_i_rate_a_s, 0.0),)

    def plausible(reading: tuple[float, ...]) -> str:
        v, _i = reading
        if not s.cell_v_min <= v <= s.cell_v_max:
            return f"cell voltage {v:.3f} V outside {s.cell_v_min:g}-{s.cell_v_max:g} V"
        return ""

    return Supervisor("cycler", limits, cfg.run.dt_s, watchdog(cfg), plausible)


async def open_adapter(site_name: str, cfg: Config, rest: tuple[float, ...],
                       may_energize: Callable[[], bool] | None = None) -> DeviceAdapter:
    """Connect and ready the device of a rig site; raises BridgeError naming the URL (or
    ConfigError naming the identity key, or ReadyingStopped), with the link closed again."""
    if site_name == "engine":
        return await _open_dyno(cfg, rest, may_energize)
    if site_name == "battery":
        return await _open_cycler(cfg, rest, may_energize)
    raise ValueError(f"site {site_name} drives no device")


async def _open_dyno(cfg: Config, rest: tuple[float, ...],
                     may_energize: Callable[[], bool] | None) -> DeviceAdapter:
    from idhil.bridges.devices.dyno import Dyno, DynoConfig, DynoLimits

    rig = cfg.sites.engine
    limits = DynoLimits(max_speed_rad_s=cfg.safety.dyno_max_speed_rad_s,
                        max_torque_nm=cfg.safety.dyno_max_torque_nm,
                        idle_speed_rad_s=cfg.engine.idle_rpm * RPM)
    # The exchange runs beside the step and its readback is used a step later, so its
    # timeout is the point at which the device counts as not answering (the heartbeat
    # watchdog trips earlier on a device that keeps answering late).
    dyno = Dyno(DynoConfig(rig.dyno_ak, rig.dyno_can, limits=limits, step_s=cfg.run.dt_s,
                           can_timeout_s=DEVICE_TIMEOUT_S,
                           ak_watchdog_s=rig.dyno_watchdog_s or None))
    try:
        await dyno.connect()
        require_identity("sites.engine.dyno_version", rig.dyno_version, await dyno.version(),
                         f"test bed at {rig.dyno_ak}")
        await dyno.remote()  # sets the AK watchdog and reads it back
        log.info("dyno in remote; AK watchdog %s", _seconds(dyno.watchdog_s))
        _energize_gate(may_energize, "starting the test bed")
        await dyno.start(wait=True)
    except BaseException:
        await dyno.close(safe=False)  # a failure past remote() has gone safe already
        raise

    async def exchange(cmd: tuple[float, ...]) -> tuple[float, ...]:
        r = await dyno.step(cmd[0], cmd[1])
        return (r.speed_rad_s, r.torque_nm)

    return DeviceAdapter("dyno", exchange, dyno.safe_state, lambda: dyno.close(safe=True),
                         dyno_supervisor(cfg), rest)


async def _open_cycler(cfg: Config, rest: tuple[float, ...],
                       may_energize: Callable[[], bool] | None) -> DeviceAdapter:
    from idhil.bridges.devices.cycler import Cycler, CyclerConfig

    bat = cfg.sites.battery
    cycler = Cycler(CyclerConfig(bat.cycler, timeout_s=DEVICE_TIMEOUT_S,
                                 watchdog_s=bat.cycler_watchdog_s or None))
    try:
        await cycler.connect()
        require_identity("sites.battery.cycler_idn", bat.cycler_idn, await cycler.identify(),
                         f"cycler at {bat.cycler}")
        await cycler.remote()  # sets the watchdog (SCPI) and reads it back
        log.info("cycler in remote; watchdog %s", _seconds(cycler.watchdog_s))
        await cycler.set_current(0.0)
        _energize_gate(may_energize, "switching the output on")
        await cycler.output(True)
    except BaseException:
        await cycler.close(safe=False)
        raise

    async def exchange(cmd: tuple[float, ...]) -> tuple[float, ...]:
        r = await cycler.set_current(cmd[0])
        return (r.voltage_v, r.current_a)

    return DeviceAdapter("cycler", exchange, cycler.safe_state,
                         lambda: cycler.close(safe=True), cycler_supervisor(cfg), rest)


def _seconds(value: float | None) -> str:
    return "not set (the device's own)" if value is None else f"{value:g} s, verified"
