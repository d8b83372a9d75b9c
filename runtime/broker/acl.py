"""Who may write and read which topic: the mosquitto ACL of every broker idhil configures.

`idhil secure init` writes it next to its TLS config, and the private broker of sim-only
`--realtime` (broker.credentials) starts with it, so on either only the operator and the
e-stop button clear a latch, only the operator arms a run, and each site writes only the
coupling signals it owns. A principal is a user name: a certificate's common name on a
secured broker, a user of the password file on the private one.
"""

from __future__ import annotations

from idhil.runtime.broker import topics
from idhil.runtime.config.names import LINK_ROUTES, SITES

OPERATOR = "operator"
ESTOP = "estop"  # the operator's emergency-stop button
PRINCIPALS = (*SITES, OPERATOR, ESTOP)


def sent_signals(site: str) -> tuple[str, ...]:
    """Coupling signals `site` publishes (from the case study's link routes)."""
    return tuple(sig for sig, (src, _values, _dst) in LINK_ROUTES.items() if src == site)


def received_signals(site: str) -> tuple[str, ...]:
    """Coupling signals `site` subscribes to."""
    return tuple(sig for sig, (_src, _values, dst) in LINK_ROUTES.items() if dst == site)


def acl_text(campaign: str = "+") -> str:
    """The mosquitto ACL: per user, what it may write and read; everything else is denied.

    A site writes its own data signals, status (also its last will, which mosquitto checks
    against the ACL at CONNECT), pong, record, progress and its own e-stop topic (its
    supervisor's press, retained); it reads the data it receives, control, its own package,
    every e-stop and the clear. Only the operator writes control, packages and the lease; it
    reads status, pong, record, progress and e-stops of every site, raises e-stops and clears
    them (removing a press's retained message takes writing its topic). The e-stop button
    raises its own e-stop, reads the others' (to know which presses to clear) and clears.
    """
    def t(*parts: str) -> str:
        return "/".join((topics.ROOT, campaign, *parts))

    lines = [
        "# Written by idhil. Only the topics listed are accessible; the lines before the",
        "# first `user` apply to anonymous clients, and there are none.",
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
              f"topic readwrite {t('estop', '+')}", f"topic readwrite {t('clear')}",
              f"topic readwrite {t('lease')}"]
    lines += [f"topic read {t(kind, '+')}"
              for kind in ("status", "pong", "record", "progress")]
    lines += ["", f"user {ESTOP}", f"topic readwrite {t('estop', '+')}",
              f"topic write {t('clear')}", f"topic read {t('status', '+')}"]
    return "\n".join(lines) + "\n"
