"""`idhil secure init DIR`: the broker as trust boundary, made from nothing but a folder.

A real engine and battery sit behind the sites, so nobody may reach the broker without TLS to
a broker certificate signed by the campaign CA and a client certificate signed by the same CA.
The certificate is the identity: its common name is the MQTT username the ACL applies
(`use_identity_as_username`), and the client id too (`use_username_as_clientid`), so a
principal can neither claim another's name nor take over another's session by borrowing its
client id. Once in, the ACL lets each principal publish only what it owns (`acl_text`).
What lands in DIR:

    ca/ca.crt, ca/ca.key            the campaign CA; ca.key never leaves this machine
    broker/mosquitto.conf           TLS listener, certificates required, identity, ACL
    broker/broker.crt, broker.key   the broker's certificate for the given hosts (SAN)
    broker/acl                      topic rights
    broker/ca.crt                   the CA certificate the broker checks clients against
    <name>/ca.crt, <name>.crt/.key  what principal <name> needs: copy this folder to its machine
    <name>/<name>.toml              the [realtime] keys to merge into its campaign config
    <site>/data_plane.key           the campaign's key authenticating UDP samples (sites only)

Principals: the three sites (vehicle, engine, battery), the operator (the coordinator) and the
e-stop button (`idhil estop`: its own certificate, so pressing it never takes over the
coordinator's session). Keys and certificates are made with the `cryptography` package (no
shell-out, no temporary files, and the key never crosses a process boundary). Secrets are
never printed or logged: the command prints paths only.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import pwd
import re
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

import tomli_w
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from idhil.runtime.broker import topics
from idhil.runtime.config.names import LINK_ROUTES, SITES

OPERATOR = "operator"
ESTOP = "estop"  # the operator's emergency-stop button
PRINCIPALS = (*SITES, OPERATOR, ESTOP)
BROKER_USER = "mosquitto"  # whom mosquitto drops to when started as root (its `user` default)

CA_DAYS = 3650
LEAF_DAYS = 825  # the longest leaf lifetime common TLS stacks accept without complaint

# One level of a topic: no separators or wildcards, not a $-topic, nothing that would split an
# ACL or config line. "+" alone is the wildcard for "any campaign".
_CAMPAIGN = re.compile(r"^[^/#+$\s\x00][^/#+\s\x00]*$")
_HOSTNAME = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                       r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")


class SecureError(ValueError):
    """Bad input to `secure init` (the CLI prints the message and exits with 2)."""


@dataclass(frozen=True)
class PrincipalFiles:
    """What one principal (a site or the operator) needs to connect; copy `folder` to it."""

    name: str
    folder: Path
    ca_file: Path
    cert_file: Path
    key_file: Path
    config_file: Path  # the [realtime] TOML snippet
    udp_key_file: Path | None = None  # sites: the data plane's key
    @property
    def username(self) -> str:
        return self.name


@dataclass(frozen=True)
class SecureLayout:
    """Paths of everything `init` wrote, and the broker URL the snippets point at."""

    dir: Path
    campaign: str
    port: int
    broker_url: str
    ca_cert: Path
    ca_key: Path
    broker_ca: Path  # the CA certificate again, where the broker's user can read it
    server_cert: Path
    server_key: Path
    mosquitto_conf: Path
    acl_file: Path
    principals: dict[str, PrincipalFiles]


def sent_signals(site: str) -> tuple[str, ...]:
    """Coupling signals `site` publishes (from the case study's link routes)."""
    return tuple(sig for sig, (src, _values, _dst) in LINK_ROUTES.items() if src == site)


def received_signals(site: str) -> tuple[str, ...]:
    """Coupling signals `site` subscribes to."""
    return tuple(sig for sig, (_src, _values, dst) in LINK_ROUTES.items() if dst == site)


def acl_text(campaign: str = "+") -> str:
    """The mosquitto ACL: per user (a certificate's common name), what it may write and read;
    everything else is denied.

    A site writes its own data signals, status (also its last will, which mosquitto checks
    against the ACL at CONNECT), pong, record, progress and its own e-stop topic (its
    supervisor); it reads the data it receives, control, its own package, every e-stop and the
    clear. Only the operator writes control and packages; it reads status, pong, record,
    progress and e-stops of every site, and raises and clears e-stops. The e-stop button
    writes its own e-stop and the clear.
    """
    def t(*parts: str) -> str:
        return "/".join((topics.ROOT, campaign, *parts))

    lines = [
        "# Written by `idhil secure init`. Only the topics listed are accessible; the lines",
        "# before the first `user` apply to anonymous clients, and there are none.",
    ]
    for site in SITES:
        lines += ["", f"user {site}"]
        lines += [f"topic write {t('data', sig)}" for sig in sent_signals(site)]
        lines += [f"topic write {t(kind, site)}"
                  for kind in ("status", "pong", "record", "progress", "estop")]
        lines += [f"topic read {t('data', sig)}" for sig in received_signals(site)]
        lines += [f"topic read {t('control')}", f"topic read {t('package', site)}",
                  f"topic read {t('estop', '+')}", f"topic read {t('clear')}"]
    lines += ["", f"user {OPERATOR}",
              f"topic write {t('control')}", f"topic write {t('package', '+')}",
              f"topic write {t('estop', OPERATOR)}", f"topic readwrite {t('clear')}"]
    lines += [f"topic read {t(kind, '+')}"
              for kind in ("status", "pong", "record", "progress", "estop")]
    lines += ["", f"user {ESTOP}", f"topic write {t('estop', ESTOP)}",
              f"topic write {t('clear')}", f"topic read {t('status', '+')}"]
    return "\n".join(lines) + "\n"


def mosquitto_conf_text(layout: SecureLayout, bind: str) -> str:
    """One TLS listener; credentials and a CA-signed client certificate both required."""
    return "\n".join([
        "# Written by `idhil secure init`: start with  mosquitto -c <this file>",
        "# Started as root, mosquitto runs as user mosquitto, who must own this folder.",
        "per_listener_settings false",
        "persistence false",
        # The data plane bursts at 100 Hz per signal; the sim-only broker uses the same limit.
        "max_queued_messages 100000",
        # Nagle off towards clients: with it on, a sample waits for the ACK of the one
        # before and arrives a step late (docs/decisions.md#nagle).
        "set_tcp_nodelay true",
        f"listener {layout.port} {bind}",
        f"cafile {layout.broker_ca}",
        f"certfile {layout.server_cert}",
        f"keyfile {layout.server_key}",
        "tls_version tlsv1.2",  # the minimum; TLS 1.3 is negotiated when both ends have it
        "require_certificate true",
        # The certificate is the principal: its CN is the username the ACL applies and the
        # client id, so nobody claims another's name or kicks another's session off.
        "use_identity_as_username true",
        "use_username_as_clientid true",
        "allow_anonymous false",
        f"acl_file {layout.acl_file}",
        "",
    ])


def init(
    dir: Path,
    campaign: str = "+",
    hosts: tuple[str, ...] = ("127.0.0.1", "localhost"),
    port: int = 8883,
    *,
    bind: str = "127.0.0.1",
    force: bool = False,
) -> SecureLayout:
    """Write CA, broker and principal certificates, keys, mosquitto.conf, ACL, snippets.

    Raises SecureError for bad input, or if `dir` exists and is not empty (unless `force`, which
    overwrites the files this writes and leaves any others alone).
    """
    _check_campaign(campaign)
    port = _check_port(port)
    hosts = _check_hosts(hosts)
    _check_bind(bind)
    root = _check_destination(dir, force)
    owner = _broker_owner()
    if owner is not None:
        _check_reachable(root, owner)
    layout = _plan(root, campaign, hosts, port)
    _make_folders(layout)
    ca_key, ca_cert = _write_ca(layout)
    _write_server(layout, ca_key, ca_cert, hosts)
    _write_principals(layout, ca_key, ca_cert)
    _write_public(layout.acl_file, acl_text(campaign).encode())
    _write_public(layout.mosquitto_conf, mosquitto_conf_text(layout, bind).encode())
    if owner is not None:
        broker = layout.mosquitto_conf.parent
        for path in (broker, *broker.iterdir()):
            os.chown(path, *owner, follow_symlinks=False)
    return layout


def _check_destination(dir: Path, force: bool) -> Path:
    root = Path(dir).expanduser().resolve()
    if re.search(r"\s", str(root)):
        # mosquitto.conf values end at the first space, so such a path cannot be named there.
        raise SecureError(f"secure init: '{root}' contains whitespace; mosquitto cannot use it")
    if root.exists() and not root.is_dir():
        raise SecureError(f"secure init: '{root}' exists and is not a directory")
    if root.is_dir() and any(root.iterdir()) and not force:
        raise SecureError(f"secure init: '{root}' is not empty (use --force to overwrite)")
    return root


def _plan(root: Path, campaign: str, hosts: tuple[str, ...], port: int) -> SecureLayout:
    principals = {
        name: PrincipalFiles(
            name=name, folder=root / name, ca_file=root / name / "ca.crt",
            cert_file=root / name / f"{name}.crt", key_file=root / name / f"{name}.key",
            config_file=root / name / f"{name}.toml",
            udp_key_file=root / name / "data_plane.key" if name in SITES else None,
        )
        for name in PRINCIPALS
    }
    broker = root / "broker"
    return SecureLayout(
        dir=root, campaign=campaign, port=port, broker_url=f"mqtts://{_url_host(hosts[0])}:{port}",
        ca_cert=root / "ca" / "ca.crt", ca_key=root / "ca" / "ca.key",
        broker_ca=broker / "ca.crt", server_cert=broker / "broker.crt",
        server_key=broker / "broker.key", mosquitto_conf=broker / "mosquitto.conf",
        acl_file=broker / "acl", principals=principals,
    )


def _make_folders(layout: SecureLayout) -> None:
    # DIR itself holds nothing secret, so others may pass through it (the broker must);
    # each folder below guards its own contents.
    root = layout.dir
    root.mkdir(mode=0o755, parents=True, exist_ok=True)
    root.chmod(0o755)
    folders = (root / "ca", layout.mosquitto_conf.parent,
               *(p.folder for p in layout.principals.values()))
    for folder in folders:
        folder.mkdir(mode=0o700, exist_ok=True)
        folder.chmod(0o700)


def _write_ca(layout: SecureLayout) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = _ca_certificate(ca_key)
    _write_secret(layout.ca_key, _key_pem(ca_key))
    ca_pem = ca_cert.public_bytes(serialization.Encoding.PEM)
    _write_public(layout.ca_cert, ca_pem)
    _write_public(layout.broker_ca, ca_pem)  # ca/ stays closed to the broker's user
    return ca_key, ca_cert


def _write_server(layout: SecureLayout, ca_key: ec.EllipticCurvePrivateKey,
                  ca_cert: x509.Certificate, hosts: tuple[str, ...]) -> None:
    server_key = ec.generate_private_key(ec.SECP256R1())
    san = [x509.IPAddress(ipaddress.ip_address(h)) if _is_ip(h) else x509.DNSName(h)
           for h in hosts]
    server = _leaf_certificate(ca_cert, ca_key, server_key, "idhil-broker",
                               ExtendedKeyUsageOID.SERVER_AUTH, san)
    _write_secret(layout.server_key, _key_pem(server_key))
    _write_public(layout.server_cert, server.public_bytes(serialization.Encoding.PEM))


def _write_principals(layout: SecureLayout, ca_key: ec.EllipticCurvePrivateKey,
                      ca_cert: x509.Certificate) -> None:
    """Each principal's key, certificate, CA copy and config snippet; the sites also get the
    campaign's data-plane key (one key for all: each site authenticates what it sends and
    checks what it receives with it)."""
    ca_pem = ca_cert.public_bytes(serialization.Encoding.PEM)
    udp_key = secrets.token_bytes(32).hex().encode() + b"\n"
    for p in layout.principals.values():
        key = ec.generate_private_key(ec.SECP256R1())
        cert = _leaf_certificate(ca_cert, ca_key, key, p.name, ExtendedKeyUsageOID.CLIENT_AUTH,
                                 [])
        _write_secret(p.key_file, _key_pem(key))
        _write_public(p.cert_file, cert.public_bytes(serialization.Encoding.PEM))
        _write_public(p.ca_file, ca_pem)
        if p.udp_key_file is not None:
            _write_secret(p.udp_key_file, udp_key)
        _write_public(p.config_file, _snippet(layout, p).encode())


def secure_command(args: argparse.Namespace) -> int:
    """`idhil secure init DIR [--campaign NAME] [--port N] [--host H ...] [--bind A] [--force]`.

    Prints the paths written (never a secret). Raises SecureError for bad input.
    """
    def option(name: str, default: object) -> object:
        # An option left out is None; a given one, even 0 or "", is checked as given.
        value = getattr(args, name, None)
        return default if value is None else value

    layout = init(
        Path(args.dir), campaign=str(option("campaign", "+")),
        hosts=tuple(option("host", ("127.0.0.1", "localhost"))),
        port=option("port", 8883), bind=str(option("bind", "127.0.0.1")),
        force=bool(option("force", False)),
    )
    print(f"CA:         {layout.ca_cert}  (keep {layout.ca_key.name} on this machine)")
    print(f"broker:     mosquitto -c {layout.mosquitto_conf}")
    print(f"            listens on {layout.broker_url} (campaign {layout.campaign})")
    for p in layout.principals.values():
        print(f"{p.name + ':':<11} {p.folder}/  -> merge {p.config_file.name} into its config")
    return 0


# --- input checks ----------------------------------------------------------------------------


def _check_campaign(campaign: str) -> None:
    if campaign != "+" and not _CAMPAIGN.match(campaign):
        raise SecureError(
            f"secure init: campaign '{campaign}' must be one topic level (no '/', '+', '#', "
            "spaces, leading '$') or '+' for any campaign"
        )


def _check_port(port: int | str) -> int:
    try:
        n = int(port)
    except (TypeError, ValueError):
        raise SecureError(f"secure init: port '{port}' is not a number") from None
    if not 1 <= n <= 65535:
        raise SecureError(f"secure init: port {n} is not in 1..65535")
    return n


def _check_hosts(hosts: tuple[str, ...]) -> tuple[str, ...]:
    hosts = tuple(dict.fromkeys(h.strip() for h in hosts))  # order kept: hosts[0] is the URL's
    if not hosts:
        raise SecureError("secure init: at least one broker host is needed")
    for h in hosts:
        if not (_is_ip(h) or _HOSTNAME.match(h)):
            raise SecureError(f"secure init: host '{h}' is neither an IP address nor a DNS name")
    return hosts


def _check_bind(bind: str) -> None:
    if not _is_ip(bind):
        raise SecureError(f"secure init: bind address '{bind}' is not an IP address")


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _broker_owner() -> tuple[int, int] | None:
    """(uid, gid) that the broker's files must belong to, or None to keep them ours.

    Started as root, mosquitto drops to the user `mosquitto` before it reads its key and ACL
    (2.0.11 exits when it cannot open them). So when root runs this, broker/ is handed to that
    user, and its secrets stay 0600. Run as anyone else, mosquitto
    runs as that same user and nothing needs handing over.
    """
    if os.geteuid() != 0:
        return None
    try:
        entry = pwd.getpwnam(BROKER_USER)
    except KeyError:
        return None
    return entry.pw_uid, entry.pw_gid


def _check_reachable(root: Path, owner: tuple[int, int]) -> None:
    """The broker's user must be able to walk down to DIR/broker; say so before writing."""
    uid, gid = owner
    for folder in reversed((root, *root.parents)):
        if not folder.exists():
            return  # created below with mode 0755
        st = folder.stat()
        if st.st_uid == uid:
            ok = st.st_mode & stat.S_IXUSR
        elif st.st_gid == gid:
            ok = st.st_mode & stat.S_IXGRP
        else:
            ok = st.st_mode & stat.S_IXOTH
        if not ok and folder != root:
            raise SecureError(
                f"secure init: mosquitto started as root runs as user '{BROKER_USER}', which "
                f"cannot enter {folder} (mode {stat.S_IMODE(st.st_mode):o}); choose another DIR"
            )


# --- certificates ----------------------------------------------------------------------------


def _validity(days: int) -> tuple[dt.datetime, dt.datetime]:
    now = dt.datetime.now(dt.UTC)
    # A little slack backwards: a site whose clock is a few minutes behind must still accept.
    return now - dt.timedelta(hours=1), now + dt.timedelta(days=days)


def _ca_certificate(key: ec.EllipticCurvePrivateKey) -> x509.Certificate:
    name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "idhil"),
                      x509.NameAttribute(NameOID.COMMON_NAME, "idhil campaign CA")])
    not_before, not_after = _validity(CA_DAYS)
    return (
        x509.CertificateBuilder()
        .subject_name(name).issuer_name(name).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before).not_valid_after(not_after)
        # path_length 0: this CA signs leaves only, never another CA.
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(
            digital_signature=False, content_commitment=False, key_encipherment=False,
            data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
            encipher_only=False, decipher_only=False), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                       critical=False)
        .sign(key, hashes.SHA256())
    )


def _leaf_certificate(
    ca_cert: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    key: ec.EllipticCurvePrivateKey,
    common_name: str,
    usage: x509.ObjectIdentifier,
    san: list[x509.GeneralName],
) -> x509.Certificate:
    not_before, not_after = _validity(LEAF_DAYS)
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "idhil"),
                                 x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
        .issuer_name(ca_cert.subject).public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before).not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.KeyUsage(
            digital_signature=True, content_commitment=False, key_encipherment=False,
            data_encipherment=False, key_agreement=False, key_cert_sign=False, crl_sign=False,
            encipher_only=False, decipher_only=False), critical=True)
        # A client certificate cannot pose as the broker, nor the broker's as a client.
        .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                       critical=False)
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski),
                       critical=False)
    )
    if san:
        builder = builder.add_extension(x509.SubjectAlternativeName(san), critical=False)
    return builder.sign(ca_key, hashes.SHA256())


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    # Unencrypted: mosquitto and the unattended site processes load it without a prompt; the
    # file mode (0600) is what protects it.
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


# --- files -----------------------------------------------------------------------------------


def _write_secret(path: Path, data: bytes) -> None:
    _write(path, data, 0o600)


def _write_public(path: Path, data: bytes) -> None:
    _write(path, data, 0o644)


def _write(path: Path, data: bytes, mode: int) -> None:
    # Unlink first and create exclusively, so an old file with a looser mode, or a symlink
    # planted in its place, is never written through.
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, mode)
    try:
        os.fchmod(fd, mode)  # the umask may have narrowed a public file; secrets stay 0600
        os.write(fd, data)
    finally:
        os.close(fd)


def _snippet(layout: SecureLayout, p: PrincipalFiles) -> str:
    rt = {
        "broker": layout.broker_url,
        # The broker takes the name from the certificate; idhil uses it to know who it is
        # (e.g. the e-stop topic it may write).
        "username": p.username,
        "ca_file": str(p.ca_file),
        "cert_file": str(p.cert_file),
        "key_file": str(p.key_file),
    }
    if p.udp_key_file is not None:
        rt["udp_key_file"] = str(p.udp_key_file)
    table = {"realtime": rt}
    head = (f"# Broker access of '{p.name}', written by `idhil secure init`: merge into its\n"
            "# campaign config. Paths are absolute; edit them if you move this folder.\n")
    return head + tomli_w.dumps(table)
