"""Who may act on the console: the operator's token, the sessions it opens, and the checks
every action request passes before anything looks at what it asks.

Read-only is the default: anyone who reaches the port sees the campaign. Acting needs the
operator's token (`idhil secure init` writes operator/console.token and names it in
operator.toml as realtime.console_token_file; without one the coordinator makes one in the
campaign folder). Logging in with it opens a session: an HttpOnly, SameSite=Strict cookie and
a per-session CSRF token the page sends back in a header with every action. An action request
must also come from the console's own origin (Origin header), carry a request id never used
before in its session (a replayed request is refused) and be JSON.
"""

from __future__ import annotations

import hmac
import os
import secrets
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from idhil.runtime.campaign.campaign import CampaignError

TOKEN_BYTES = 32  # 256 bits: not to be guessed
MIN_TOKEN_CHARS = 32
SESSION_LIMIT = 32  # sessions kept at once; the oldest goes first
SESSION_TTL_S = 12 * 3600.0  # a shift
REQUEST_IDS_KEPT = 512  # per session: ids of the requests seen (replays are refused)
COOKIE = "idhil_console"
CSRF_HEADER = "X-Idhil-Csrf"


class AccessError(CampaignError):
    """A token file that cannot be used (the command line says so and exits 2)."""


def read_token(path: Path) -> str:
    try:
        token = path.read_text(encoding="utf-8").strip()
    except OSError as exc:
        raise AccessError(f"console token {path}: {exc.strerror}") from None
    if len(token) < MIN_TOKEN_CHARS:
        raise AccessError(f"console token {path}: shorter than {MIN_TOKEN_CHARS} characters")
    return token


def write_token(path: Path) -> str:
    """A fresh token in a new file readable by its owner only (0600); an existing file is
    kept and read (a resumed campaign keeps its token)."""
    if path.exists():
        return read_token(path)
    token = secrets.token_hex(TOKEN_BYTES)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    try:
        os.write(fd, (token + "\n").encode())
    finally:
        os.close(fd)
    return token


@dataclass
class Session:
    id: str
    csrf: str
    name: str  # who the operator said they are at login
    peer: str  # the address they came from
    created: float = field(default_factory=time.monotonic)
    seen: deque[str] = field(default_factory=lambda: deque(maxlen=REQUEST_IDS_KEPT))

    @property
    def principal(self) -> str:
        """Who did it, as the records and the sites' logs name it."""
        return f"operator:{self.name}@{self.peer} (console)"

    def first_use(self, request_id: str) -> bool:
        """True the first time a request id is seen in this session."""
        if request_id in self.seen:
            return False
        self.seen.append(request_id)
        return True


@dataclass
class Access:
    token: str
    sessions: dict[str, Session] = field(default_factory=dict)

    def login(self, token: str, name: str, peer: str) -> Session | None:
        """A new session if `token` is the operator's (compared in constant time)."""
        if not hmac.compare_digest(token.encode(), self.token.encode()):
            return None
        self._expire()
        while len(self.sessions) >= SESSION_LIMIT:
            self.sessions.pop(next(iter(self.sessions)))
        s = Session(secrets.token_urlsafe(32), secrets.token_urlsafe(32), name, peer)
        self.sessions[s.id] = s
        return s

    def session(self, cookie: str | None) -> Session | None:
        self._expire()
        return self.sessions.get(cookie or "")

    def logout(self, cookie: str | None) -> None:
        self.sessions.pop(cookie or "", None)

    def _expire(self) -> None:
        now = time.monotonic()
        for sid in [k for k, s in self.sessions.items() if now - s.created > SESSION_TTL_S]:
            del self.sessions[sid]


def csrf_ok(session: Session, header: str | None) -> bool:
    return header is not None and hmac.compare_digest(header.encode(), session.csrf.encode())


def same_origin(origin: str | None, scheme: str, host: str | None) -> bool:
    """The request's Origin is the console's own (a browser always sends one with a POST;
    a page of another site can never make it ours)."""
    return origin is not None and host is not None and origin == f"{scheme}://{host}"


def clean_name(name: str) -> str:
    """The name an operator gives at login, as the records keep it: printable, short."""
    kept = "".join(c for c in name if c.isalnum() or c in "._- ").strip()
    return kept[:40] or "operator"
