"""VISA resource strings, as pyvisa and instrument manuals write them, read as link URLs:

    TCPIP[board]::<host>::<port>::SOCKET     a raw SCPI socket      -> tcp://<host>:<port>
    ASRL<device path>::INSTR                 a serial line          -> serial://<device path>

The string is parsed by pyvisa's own parser (`pyvisa.rname`, imported only when a VISA string
is given: it costs about a second to import on a loaded 2-core machine, which a site that
writes URLs should not pay). What pyvisa leaves to the caller idhil adds: the resource class
in any case (VISA's strings are case-insensitive; pyvisa reads `SOCKET` only in capitals), a
bracketed IPv6 host (`TCPIP::[::1]::5025::SOCKET`, which pyvisa splits at its colons), and the
port's range.

The others name transports idhil does not speak and are refused with what to write instead:
TCPIP::<host>::INSTR (VXI-11) and ...::hislip0::INSTR (HiSLIP), a numbered ASRL<n>::INSTR
(its device path depends on the VISA library's own table), GPIB and USB. Line settings of a
serial resource are VISA attributes, not part of the string: the serial transport's defaults
apply (115200 baud, 8N1); write serial://<path>?baudrate=9600 for others.
"""

from __future__ import annotations

import re

from idhil.bridges.errors import UrlError

_IPV6 = re.compile(r"::(\[[0-9A-Fa-f:.]+\])::")
_HOST_STANDIN = "idhil-ipv6-host"  # stands for a bracketed host while pyvisa parses


def looks_like_visa(text: str) -> bool:
    return "::" in text and "://" not in text


def visa_to_url(text: str) -> str:
    """The link URL a VISA resource string stands for (UrlError naming it otherwise)."""
    try:
        from pyvisa import rname
    except ImportError:
        raise UrlError(text, "reading a VISA resource string needs pyvisa: pip install pyvisa "
                       "(or write the URL: tcp://HOST:PORT, serial:///dev/...)") from None
    s = text.strip()
    ipv6 = _IPV6.search(s)
    if ipv6:
        s = s[: ipv6.start(1)] + _HOST_STANDIN + s[ipv6.end(1) :]
    head, sep, last = s.rpartition("::")
    try:
        r = rname.parse_resource_name(f"{head}{sep}{last.upper()}" if sep else s)
    except rname.InvalidResourceName as exc:
        raise UrlError(text, f"not a VISA resource string: {' '.join(str(exc).split())}"
                       ) from None
    if isinstance(r, rname.TCPIPSocket):
        host = ipv6.group(1) if ipv6 else r.host_address
        if not r.port.isdigit() or not 0 < int(r.port) <= 65535:
            raise UrlError(text, f"port {r.port} out of range")
        return f"tcp://{host}:{int(r.port)}"
    if isinstance(r, rname.ASRLInstr):
        if r.board.startswith("/"):
            return f"serial://{r.board}"
        raise UrlError(text, "a numbered serial resource has no portable device path; write "
                       "ASRL/dev/ttyUSB0::INSTR or serial:///dev/ttyUSB0?baudrate=...")
    if isinstance(r, rname.TCPIPInstr):
        raise UrlError(text, "VXI-11 and HiSLIP resources are not spoken; use the "
                       "instrument's raw SCPI socket, TCPIP::<host>::<port>::SOCKET (often "
                       "port 5025)")
    raise UrlError(text, "only TCPIP::<host>::<port>::SOCKET and ASRL<path>::INSTR VISA "
                   "resources are spoken (or a URL: tcp://, serial://)")
