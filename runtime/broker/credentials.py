"""Credentials made for one campaign: the private broker of sim-only `--realtime`.

The broker idhil starts for a sim-only real-time campaign listens on loopback only, but any
process on the machine can reach loopback; so it is no more open than a broker of `idhil
secure init`: no anonymous access, one user per principal (the sites, the operator, the
e-stop button) with a random password, and the same ACL (broker.acl). What lands in the
folder (0700; each secret 0600):

    <name>.password     principal <name>'s password
    estop.toml          [realtime] keys for `idhil estop <this file>` (press and clear)

The password file (PBKDF2-SHA512 hashes, mosquitto's `$7$` format) and the ACL go where the
broker can read them (broker.mosquitto.Broker writes them next to its config).

The password hash is the one mosquitto_passwd writes (PBKDF2-HMAC-SHA512, 101 rounds, a
12-byte salt, both base64): made here so that no binary beyond mosquitto itself is needed.
"""

from __future__ import annotations

import base64
import hashlib
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

import tomli_w

from idhil.runtime.broker.acl import PRINCIPALS, acl_text

PBKDF2_ROUNDS = 101  # what mosquitto_passwd 2.0 uses for `$7$`


@dataclass(frozen=True)
class Credentials:
    folder: Path
    password_db: str  # the broker's password file (hashes only)
    acl: str  # the broker's ACL
    password_files: dict[str, Path]  # principal -> its password file


def password_line(user: str, password: str, salt: bytes | None = None) -> str:
    """One line of mosquitto's password file for `user`."""
    salt = salt if salt is not None else secrets.token_bytes(12)
    digest = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, PBKDF2_ROUNDS)
    return (f"{user}:$7${PBKDF2_ROUNDS}${base64.b64encode(salt).decode()}$"
            f"{base64.b64encode(digest).decode()}")


def make(folder: Path, campaign: str, broker_url: str) -> Credentials:
    """Write fresh credentials for every principal of `campaign` into `folder`."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    folder.chmod(0o700)
    lines, files = [], {}
    for name in PRINCIPALS:
        password = secrets.token_urlsafe(24)
        lines.append(password_line(name, password))
        files[name] = folder / f"{name}.password"
        _write(files[name], password + "\n", 0o600)
    creds = Credentials(folder, "\n".join(lines) + "\n", acl_text(campaign), files)
    estop = {"campaign": {"name": campaign},
             "realtime": {"broker": broker_url, "username": "estop",
                          "password_file": str(files["estop"])}}
    _write(folder / "estop.toml", "# `idhil estop` on this campaign's private broker\n"
           + tomli_w.dumps(estop), 0o600)
    return creds


def _write(path: Path, text: str, mode: int) -> None:
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, mode)
    try:
        os.write(fd, text.encode())
    finally:
        os.close(fd)
