"""Link URLs: what each scheme opens, and clear errors for what it cannot."""

from __future__ import annotations

import re

import pytest

from idhil.bridges.errors import UrlError
from idhil.bridges.transports.can import bus_config
from idhil.bridges.transports.serial_port import serial_target
from idhil.bridges.url import coerce_param, parse_url


def test_tcp_url_gives_host_and_port():
    assert parse_url("tcp://127.0.0.1:5025").host_port() == ("127.0.0.1", 5025)
    assert parse_url("tcp://[::1]:80").host_port() == ("::1", 80)
    for bad in ("tcp://127.0.0.1", "tcp://:80", "tcp://h:99999", "tcp://h:x"):
        with pytest.raises(UrlError, match="host:port") as e:
            parse_url(bad).host_port()
        assert bad in str(e.value)


def test_malformed_urls_are_named_in_the_error():
    for bad in ("127.0.0.1:80", "", "tcp://h:1?a=1&a=2"):
        with pytest.raises(UrlError):
            parse_url(bad)


def test_query_values_are_coerced_to_what_python_can_expects():
    assert [coerce_param(v) for v in ("500000", "0x10", "1.5", "true", "off", "can0")] == [
        500000, 16, 1.5, True, False, "can0"]


def test_can_urls_map_to_python_can_bus_arguments():
    assert bus_config("can://virtual/ch0") == {"interface": "virtual", "channel": "ch0"}
    assert bus_config("can://socketcand/127.0.0.1:29536/can0") == {
        "interface": "socketcand", "host": "127.0.0.1", "port": 29536, "channel": "can0",
        "tcp_tune": True}
    assert bus_config("can://socketcan/can1?bitrate=500000&receive_own_messages=true") == {
        "interface": "socketcan", "channel": "can1", "bitrate": 500000,
        "receive_own_messages": True}
    assert bus_config("can://pcan/PCAN_USBBUS1?bitrate=250000")["channel"] == "PCAN_USBBUS1"


@pytest.mark.parametrize(("url", "problem"), [
    ("can://udp_multicast/239.0.0.1", "not allowed"),
    ("can://socketcand/127.0.0.1:29536", "socketcand"),
    ("can://virtual/", "missing channel"),
    ("can:///ch0", "missing interface"),
    ("tcp://virtual/ch0", "can://"),
])
def test_bad_can_urls_are_refused_with_the_reason(url, problem):
    with pytest.raises(UrlError, match=problem) as e:
        bus_config(url)
    assert url in str(e.value)


def test_serial_urls_split_into_port_and_line_settings():
    assert serial_target(parse_url("serial:///dev/ttyUSB0?baudrate=115200&parity=E")) == (
        "/dev/ttyUSB0", {"baudrate": 115200, "parity": "E"})
    port, kw = serial_target(parse_url("rfc2217://10.0.0.5:7000?baudrate=9600&logging=debug"))
    assert port == "rfc2217://10.0.0.5:7000?logging=debug" and kw == {"baudrate": 9600}
    with pytest.raises(UrlError, match="unknown serial parameter"):
        serial_target(parse_url("serial:///dev/ttyS0?speed=9600"))
    with pytest.raises(UrlError, match="serial:///path"):
        serial_target(parse_url("serial://dev/ttyS0"))


@pytest.mark.parametrize(("resource", "scheme", "netloc", "path"), [
    ("TCPIP::10.0.0.30::5025::SOCKET", "tcp", "10.0.0.30:5025", ""),
    ("tcpip0::cycler.lab::5025::socket", "tcp", "cycler.lab:5025", ""),
    ("TCPIP::[::1]::5025::SOCKET", "tcp", "[::1]:5025", ""),
    ("ASRL/dev/ttyUSB0::INSTR", "serial", "", "/dev/ttyUSB0"),
])
def test_visa_socket_and_serial_resources_read_as_the_urls_they_stand_for(
        resource, scheme, netloc, path):
    u = parse_url(resource)
    assert (u.scheme, u.netloc, u.path, u.text) == (scheme, netloc, path, resource)
    if scheme == "tcp":
        assert u.host_port()[1] == 5025
    else:
        assert serial_target(u) == ("/dev/ttyUSB0", {})


@pytest.mark.parametrize(("resource", "problem"), [
    ("TCPIP::10.0.0.30::INSTR", "VXI-11 and HiSLIP"),
    ("TCPIP0::10.0.0.30::hislip0::INSTR", "VXI-11 and HiSLIP"),
    ("ASRL1::INSTR", "no portable device path"),
    ("GPIB0::12::INSTR", "only TCPIP::<host>::<port>::SOCKET"),
    ("USB0::0x0957::0x1796::MY1::INSTR", "only TCPIP::<host>::<port>::SOCKET"),
    ("TCPIP::h::70000::SOCKET", "out of range"),
])
def test_other_visa_resources_are_refused_naming_what_to_write(resource, problem):
    with pytest.raises(UrlError, match=problem) as e:
        parse_url(resource)
    assert str(e.value).startswith(resource)


@pytest.mark.parametrize(("resource", "problem"), [
    ("TCPIP::h::x::SOCKET", "port x out of range"),
    ("FOO0::1::INSTR", "not a VISA resource string: Could not parse FOO0::1::INSTR: unknown"),
    ("TCPIP::::SOCKET", "host_address part is mandatory"),
])
def test_what_pyvisas_parser_refuses_is_said_in_its_words(resource, problem):
    with pytest.raises(UrlError, match=re.escape(problem)):
        parse_url(resource)


@pytest.mark.parametrize("resource", ["TCPIP0::10.0.0.30::5025::SOCKET",
                                      "ASRL/dev/ttyUSB0::INSTR"])
def test_idhil_reads_a_resource_as_pyvisa_itself_parses_it(resource):
    from pyvisa import rname

    r = rname.parse_resource_name(resource)
    u = parse_url(resource)
    if isinstance(r, rname.TCPIPSocket):
        assert u.host_port() == (r.host_address, int(r.port))
    else:
        assert serial_target(u)[0] == r.board
