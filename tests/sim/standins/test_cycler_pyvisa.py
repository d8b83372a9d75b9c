"""The cycler stand-in as pyvisa sees it: pyvisa with the pyvisa-py backend, the client
instrument software uses, over a raw SCPI socket (TCPIP::host::port::SOCKET) and a serial
line (ASRL<path>::INSTR, here a pseudo-terminal)."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable
from typing import Any

import pytest
import pyvisa

from idhil.sim.rig import IDEAL
from idhil.sim.standins.cycler_device import CyclerDeviceConfig
from idhil.sim.standins.serve import StandinOptions, start_standin

# MEAS:CURR? reads back the set point exactly at once on the ideal rig; the protocol is what
# is tested here (the rig's physics in test_standin_cycler).
IDEAL_RIG = StandinOptions(cycler=CyclerDeviceConfig(rig=IDEAL))


def visa_resource(address: str) -> str:
    if address.startswith("tcp://"):
        host, port = address.removeprefix("tcp://").rsplit(":", 1)
        return f"TCPIP::{host}::{port}::SOCKET"
    return f"ASRL{address}::INSTR"


def with_instrument(resource: str, body: Callable[[Any], Any]) -> Any:
    """Open `resource` with pyvisa-py (Nagle off on a socket, as 10 ms exchanges need) and
    run `body` on it; blocking, for a thread."""
    rm = pyvisa.ResourceManager("@py")
    inst = rm.open_resource(resource, read_termination="\n", write_termination="\n",
                            timeout=2000)
    try:
        if resource.startswith("TCPIP"):
            # pyvisa-py refuses VI_ATTR_TCPIP_NODELAY on a socket session: set it on the socket
            sock = inst.visalib.sessions[inst.session].interface
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return body(inst)
    finally:
        inst.close()
        rm.close()


def session(inst: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"idn": inst.query("*IDN?"), "version": inst.query("SYST:VERS?"),
                           "esr": int(inst.query("*ESR?")), "opc": inst.query("*OPC?")}
    inst.write("*CLS")
    inst.write("SYST:REM")
    inst.write("SOUR:CURR 1500 mA")
    inst.write("OUTP ON")
    out["current"] = float(inst.query("MEAS:CURR?"))
    out["max"] = float(inst.query("SOUR:CURR? MAX"))
    out["stb"] = int(inst.query("*STB?"))
    out["errors"] = inst.query("SYST:ERR?")
    inst.timeout = 200
    try:
        inst.query("SYST:BOGUS?")  # an undefined query: refused, so nothing to read
    except pyvisa.errors.VisaIOError as exc:
        out["unknown"] = exc.error_code
    inst.timeout = 2000
    out["unknown_error"] = inst.query("SYST:ERR?")
    out["esr_after"] = int(inst.query("*ESR?"))
    inst.write("SYST:BOGUS")
    inst.write("SOUR:CURR 9999")
    out["all"] = inst.query("SYST:ERR:ALL?")  # both queued errors in one line
    out["all_after"] = inst.query("SYST:ERR:ALL?")
    inst.write("OUTP OFF;:SYST:LOC")
    return out


@pytest.mark.parametrize("listen", ["tcp://127.0.0.1:0", "serial+pty://"])
def test_pyvisa_talks_to_the_stand_in_as_to_an_instrument(run, listen):
    async def main() -> dict[str, Any]:
        async with await start_standin("cycler", [listen], IDEAL_RIG) as s:
            resource = visa_resource(s.address("stream"))
            return await asyncio.to_thread(with_instrument, resource, session)

    out = run(main())
    assert out["idn"].startswith("idhil,cycler stand-in,") and out["version"] == "1999.0"
    assert out["esr"] == 128 and out["opc"] == "1"  # power on, seen by a new session
    assert out["current"] == pytest.approx(1.5) and out["max"] == 200.0
    assert out["stb"] == 0 and out["errors"] == '0,"No error"'
    assert out["unknown"] == pyvisa.constants.StatusCode.error_timeout
    assert out["unknown_error"].startswith('-113,"Undefined header')
    assert out["esr_after"] == 32  # CME
    entries = out["all"].split(',"')
    assert out["all"].startswith('-113,"Undefined header') and len(entries) == 3, out["all"]
    assert ',-222,"Data out of range' in out["all"]
    assert out["all_after"] == '0,"No error"'
