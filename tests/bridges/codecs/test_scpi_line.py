"""SCPI lines: compound commands with the path rule, parameters, responses, error entries;
arbitrary bytes only ever give the documented error."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from idhil.bridges.codecs import scpi_errors as se
from idhil.bridges.codecs.scpi_header import HeaderPattern
from idhil.bridges.codecs.scpi_line import (
    ScpiLineError,
    format_number,
    parse_line,
    parse_number,
    parse_response,
)
from idhil.bridges.errors import FrameError


def test_a_compound_line_follows_the_scpi_path_rule():
    cmds = parse_line("dev", b"SOUR:CURR 1.5;VOLT 2;:MEAS:VOLT?;*IDN?;CURR?\n")
    assert [c.nodes for c in cmds] == [("SOUR", "CURR"), ("SOUR", "VOLT"), ("MEAS", "VOLT"),
                                       ("*IDN",), ("MEAS", "CURR")]
    assert [c.query for c in cmds] == [False, False, True, True, True]
    assert cmds[0].args == ("1.5",)
    assert cmds[4].written == ("CURR",)


def test_case_whitespace_crlf_and_a_trailing_semicolon_are_tolerated():
    (c,) = parse_line("dev", "  outp on ;\r\n")
    assert c.nodes == ("OUTP",) and c.args == ("on",)  # parameters stay as written


def test_parameters_split_on_commas_outside_quotes():
    (c,) = parse_line("dev", 'SYST:TEXT "a,b;c", 2')
    assert c.args == ('"a,b;c"', "2")


@pytest.mark.parametrize(("line", "code"), [
    (b"SOUR:CURR \xff\n", se.INVALID_CHARACTER),
    ("SOUR:CURR 1;;MEAS?", se.SYNTAX_ERROR),
    ("SOUR:CURR 1,", se.SYNTAX_ERROR),
    ('SYST:TEXT "open', se.SYNTAX_ERROR),
    ("SOUR::CURR 1", se.COMMAND_ERROR),
    ("*I 1", se.COMMAND_ERROR),
    ("MEAS\x07?", se.INVALID_CHARACTER),
    ("X" * 2000, se.INPUT_BUFFER_OVERRUN),
])
def test_malformed_lines_carry_the_scpi_error_code(line, code):
    with pytest.raises(ScpiLineError) as e:
        parse_line("tcp://cycler:5025", line)
    assert e.value.code == code
    assert "tcp://cycler:5025" in str(e.value)


@settings(deadline=None)  # a loaded CI machine must not fail a property
@given(st.binary(max_size=200))
def test_parse_line_raises_nothing_but_its_error_on_arbitrary_bytes(data):
    with contextlib.suppress(ScpiLineError):
        parse_line("dev", data)


@settings(deadline=None)
@given(st.binary(max_size=200), st.integers(0, 5))
def test_parse_response_raises_nothing_but_frame_error(data, n):
    with contextlib.suppress(FrameError):
        parse_response("dev", data, n)


def test_responses_are_split_on_semicolons_outside_quotes():
    assert parse_response("dev", b'0,"No error;really";+1.0E+00\n', 2) == [
        '0,"No error;really"', "+1.0E+00"]
    with pytest.raises(FrameError, match="expected 3"):
        parse_response("dev", b"1;2\n", 3)


def test_numbers_go_out_in_nr3_and_come_back_exactly():
    for v in (0.0, -0.0, 1.5, -199.99, 3.301234, 1e-7):
        assert parse_number("dev", format_number(v)) == pytest.approx(v, rel=1e-6, abs=1e-12)
    with pytest.raises(ValueError):
        format_number(float("nan"))
    for bad in ("abc", "nan", "inf", ""):
        with pytest.raises(FrameError):
            parse_number("dev", bad)


def test_error_entries_format_and_parse():
    e = se.ScpiErrorEntry.standard(se.DATA_OUT_OF_RANGE, "500 beyond +-200")
    assert e.format() == '-222,"Data out of range;500 beyond +-200"'
    assert se.parse_error_entry("dev", e.format()) == e
    assert se.parse_error_entry("dev", '0,"No error"').code == 0
    for bad in ("0", '0,No error', 'x,"a"', ""):
        with pytest.raises(FrameError):
            se.parse_error_entry("dev", bad)


@settings(deadline=None)
@given(st.text(max_size=80))
def test_parse_error_entry_raises_only_frame_error(text):
    with contextlib.suppress(FrameError):
        se.parse_error_entry("dev", text)


def test_header_patterns_match_short_and_long_forms_and_skip_optional_nodes():
    p = HeaderPattern("[SOURce]:CURRent[:LEVel][:IMMediate][:AMPLitude]")
    for nodes in (("SOUR", "CURR"), ("SOURCE", "CURRENT", "LEVEL"), ("CURR",),
                  ("CURR", "AMPL"), ("SOUR", "CURR", "LEV", "IMM", "AMPL")):
        assert p.matches(nodes, query=False), nodes
    for nodes in (("SOURC", "CURR"), ("CURR", "VOLT"), ("SOUR",), ()):
        assert not p.matches(nodes, query=False), nodes
    assert not p.matches(("SOUR", "CURR"), query=True)
    assert HeaderPattern("*IDN?").matches(("*IDN",), query=True)
    with pytest.raises(ValueError):
        HeaderPattern("[SOURce:CURR")


def test_syst_err_all_answers_parse_into_entries_oldest_first():
    from idhil.bridges.codecs.scpi_errors import parse_error_list

    got = parse_error_list("x", '-113,"Undefined header;FOO",-222,"Data out of range"')
    assert [(e.code, e.text) for e in got] == [(-113, "Undefined header;FOO"),
                                               (-222, "Data out of range")]
    assert [e.code for e in parse_error_list("x", '0,"No error"')] == [0]
    for bad in ("", '-113,"Undefined header",', "-113,Undefined", '1,"a" 2,"b"'):
        with pytest.raises(FrameError):
            parse_error_list("x", bad)
