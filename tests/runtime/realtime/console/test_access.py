"""The console's address, its token file and its sessions."""

from __future__ import annotations

import stat

import pytest

from idhil.runtime.realtime.console import access
from idhil.runtime.realtime.console.address import ConsoleAddress, parse


@pytest.mark.parametrize(("text", "want"), [
    ("8080", ConsoleAddress("127.0.0.1", 8080)),
    ("0.0.0.0:9000", ConsoleAddress("0.0.0.0", 9000)),
    ("[::1]:9000", ConsoleAddress("::1", 9000)),
])
def test_an_address_is_a_port_with_an_optional_ip_address(text, want):
    assert parse(text) == want


@pytest.mark.parametrize(("text", "problem"), [
    ("http", "not a number"), ("70000", "not in 1..65535"), ("lab-pc:8080", "not an IP"),
])
def test_a_bad_address_names_its_problem(text, problem):
    with pytest.raises(ValueError, match=problem):
        parse(text)


def test_a_token_made_for_a_campaign_is_its_owners_alone_and_kept_on_resume(tmp_path):
    path = tmp_path / "console.token"
    token = access.write_token(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and len(token) == 64
    assert access.write_token(path) == token


def test_a_short_or_missing_token_file_is_refused_with_its_name(tmp_path):
    (tmp_path / "short").write_text("abc\n")
    with pytest.raises(access.AccessError, match="shorter than"):
        access.read_token(tmp_path / "short")
    with pytest.raises(access.AccessError, match="missing"):
        access.read_token(tmp_path / "missing")


def test_sessions_are_bounded_and_a_wrong_token_opens_none():
    a = access.Access("k" * 64)
    assert a.login("x" * 64, "eve", "10.0.0.9") is None
    first = a.login("k" * 64, "anna", "127.0.0.1")
    assert first is not None and a.session(first.id) is first
    for i in range(access.SESSION_LIMIT):
        a.login("k" * 64, f"op{i}", "127.0.0.1")
    assert a.session(first.id) is None and len(a.sessions) == access.SESSION_LIMIT


def test_a_name_given_at_login_is_kept_printable_and_short():
    assert access.clean_name("anna\n<script>") == "annascript"
    assert access.clean_name("") == "operator" and len(access.clean_name("x" * 99)) == 40

