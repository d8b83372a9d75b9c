"""MQTT topics of a campaign: data plane, control plane, records and feedforward packages.

    idhil/<campaign>/data/<signal>         coupling envelopes (binary, QoS 0)
    idhil/<campaign>/control               coordinator commands (JSON): arm, abort, ping, shutdown
    idhil/<campaign>/estop/<principal>     emergency stop (JSON); the topic names who raised it:
                                           a site's own supervisor, the operator or the e-stop
                                           button, each allowed only its own by the broker's ACL
                                           retained: the latch lives on the broker
    idhil/<campaign>/clear                 an operator clears a latched press (JSON, names it)
    idhil/<campaign>/lease                 retained claim of the coordinator holding the
                                           campaign (JSON); its last will empties it
    idhil/<campaign>/status/<site>         retained site status (JSON); last will: "gone"
    idhil/<campaign>/pong/<site>           clock-offset replies (JSON)
    idhil/<campaign>/package/<site>        what a site needs for a run: feedforward, delays (npz)
    idhil/<campaign>/record/<site>         what a site recorded in a run (npz, QoS 1)
    idhil/<campaign>/progress/<site>       a run's progress, about once a second (JSON, QoS 0,
                                           not retained): what the coordinator's line shows
"""

from __future__ import annotations

ROOT = "idhil"


def data(campaign: str, signal: str) -> str:
    return f"{ROOT}/{campaign}/data/{signal}"


def control(campaign: str) -> str:
    return f"{ROOT}/{campaign}/control"


def estop(campaign: str, principal: str = "+") -> str:
    """The e-stop topic of `principal`; the default "+" is every principal's (to subscribe)."""
    return f"{ROOT}/{campaign}/estop/{principal}"


def clear(campaign: str) -> str:
    return f"{ROOT}/{campaign}/clear"


def lease(campaign: str) -> str:
    return f"{ROOT}/{campaign}/lease"


def status(campaign: str, site: str) -> str:
    return f"{ROOT}/{campaign}/status/{site}"


def pong(campaign: str, site: str) -> str:
    return f"{ROOT}/{campaign}/pong/{site}"


def package(campaign: str, site: str) -> str:
    return f"{ROOT}/{campaign}/package/{site}"


def record(campaign: str, site: str) -> str:
    return f"{ROOT}/{campaign}/record/{site}"


def progress(campaign: str, site: str) -> str:
    return f"{ROOT}/{campaign}/progress/{site}"
