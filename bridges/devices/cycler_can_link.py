"""Cycler over CAN (bridges/dbc/cycler.dbc): one CyclerCommand per step, answered by one
CyclerFeedback carrying the command's counter. Remote mode is a bit in every command."""

from __future__ import annotations

from idhil.bridges.devices.can_exchange import CanExchange
from idhil.bridges.devices.cycler_link import CyclerCommand, CyclerMeasurement, CyclerMode
from idhil.bridges.errors import DeviceRefused


class CanCyclerLink:
    def __init__(self, url: str, connect_timeout_s: float) -> None:
        self.where = url
        self.can = CanExchange(url, "cycler", "CyclerCommand", "CyclerFeedback",
                               connect_timeout_s)
        self._remote = False

    async def connect(self) -> None:
        await self.can.connect()

    async def close(self) -> None:
        await self.can.close()

    async def identify(self, timeout_s: float) -> str | None:
        return None  # cycler.dbc carries no identity

    async def set_watchdog(self, delay_s: float, timeout_s: float) -> float | None:
        return None  # nor a watchdog command: the device's own timeout applies

    async def remote(self, on: bool, timeout_s: float) -> None:
        """Remote mode is carried by every command frame from now on; going local sends one
        frame at once (set point zero, output off, RemoteRequest 0): the bus never hangs up,
        so only that frame tells the device to give control back to its panel."""
        self._remote = on
        if not on:
            await self.can.exchange({"CurrentSetpoint": 0.0, "PowerSetpoint": 0.0, "Mode": 0,
                                     "OutputEnable": 0, "RemoteRequest": 0}, timeout_s)

    async def exchange(self, cmd: CyclerCommand, timeout_s: float) -> CyclerMeasurement:
        power = cmd.mode is CyclerMode.POWER
        fb = await self.can.exchange({
            "CurrentSetpoint": 0.0 if power else cmd.setpoint,
            "PowerSetpoint": cmd.setpoint if power else 0.0,
            "Mode": 1 if power else 0,
            "OutputEnable": int(cmd.output_on),
            "RemoteRequest": int(self._remote),
        }, timeout_s)
        if fb["Remote"] < 0.5:
            raise DeviceRefused(self.where, "cycler is not in remote mode (local panel)")
        return CyclerMeasurement(fb["Voltage"], fb["Current"], fb["OutputOn"] >= 0.5,
                                 fb["LimitActive"] >= 0.5)
