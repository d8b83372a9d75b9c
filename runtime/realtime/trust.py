"""Whether a rig may be armed over the planes it is reached by: authenticated, or said not to.

A site that drives a device arms only when nothing an outsider sends can steer it (issue 24):
the control plane is authenticated when the broker knows who each client is (TLS with a
client certificate, or a user name and password: `idhil secure init` and the private sim-only
broker both, each with its ACL); the data plane is when every sample it takes carries its
link's tag (links.authenticity), or when it travels over that authenticated broker, whose
ACL lets only a signal's sender publish it. `realtime.allow_unauthenticated` lifts the rule
for a bed on loopback (config validation refuses it for any other broker).
"""

from __future__ import annotations

from collections.abc import Sequence

from idhil.runtime.config.broker_url import broker_address
from idhil.runtime.config.schema import RealtimeConfig


def control_authenticated(rt: RealtimeConfig, broker: str) -> bool:
    tls = broker_address(broker)[2]
    return bool(tls and rt.cert_file) or bool(rt.username and rt.password_file)


def unauthenticated_planes(rt: RealtimeConfig, broker: str, inbound: Sequence[str]) -> list[str]:
    """What a rig would be reached by without authentication: [] when both planes are."""
    out = []
    control = control_authenticated(rt, broker)
    if not control:
        out.append(f"the control plane (broker {broker} without a client certificate or "
                   "password)")
    keyed = bool(rt.udp_key_file) or all(sig in rt.link_keys for sig in inbound)
    if not keyed and (rt.data_plane == "udp" or not control):
        out.append(f"the {rt.data_plane} data plane (no link keys)")
    return out
