"""The MQTT data plane: coupling samples as QoS 0 messages through the broker.

Each sample is published on `idhil/<campaign>/data/<signal>`. The site process owns the
broker session (it reconnects, it reads every message); the plane tells it what to subscribe
to and takes the messages of its topics from the session's reader (`dispatch`), matched by
MQTT's own topic rules. A sample sent while there is no broker connection is lost, as on a
cut link, and counted. With link keys (links.authenticity) each sample carries its link's
tag, and one whose tag does not check is refused and counted (`refused`): the broker's ACL
says who may publish a topic, the tag says who made the sample, whatever the broker allows.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Sequence

import aiomqtt

from idhil.runtime.broker import topics
from idhil.runtime.links.authenticity import LinkKeys
from idhil.runtime.links.data_plane import PlaneBase


class MqttPlane(PlaneBase):
    """Samples on the site's broker session (`client()`: the session's client, None while
    there is no connection); nothing to open or close of its own."""

    def __init__(
        self, campaign: str, inbound: Sequence[str],
        client: Callable[[], aiomqtt.Client | None], keys: LinkKeys | None = None,
    ) -> None:
        super().__init__()
        self._campaign = campaign
        self._inbound = {topics.data(campaign, s): s for s in inbound}
        self.keys = keys or LinkKeys()
        self._refused = 0  # samples whose tag did not check
        self._client = client
        self._tasks: set[asyncio.Task] = set()
        self.unsent = 0  # samples sent while the broker was away

    def subscriptions(self) -> list[str]:
        """Topics the session subscribes to (QoS 0) for this plane."""
        return sorted(self._inbound)

    def dispatch(self, topic: aiomqtt.Topic, payload: bytes, arrival_ns: int) -> bool:
        """A message from the session's reader: True if it was a data-plane message (and
        delivered if it is one of ours)."""
        if not topic.matches(topics.data(self._campaign, "+")):
            return False
        signal = self._inbound.get(topic.value)
        if signal is not None:
            body = self.keys.open(signal, payload)
            if body is None:
                self._refused += 1
            else:
                self._inbox.deliver(body, arrival_ns)
        return True

    @property
    def refused(self) -> int:
        return self._refused

    def send(self, signal: str, payload: bytes) -> None:
        client = self._client()
        if client is None:
            self.unsent += 1
            return
        task = asyncio.ensure_future(self._publish(client, topics.data(self._campaign, signal),
                                                   self.keys.seal(signal, payload)))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _publish(self, client: aiomqtt.Client, topic: str, payload: bytes) -> None:
        with contextlib.suppress(aiomqtt.MqttError):
            await client.publish(topic, payload, qos=0)

    async def drain(self, timeout_s: float) -> None:
        if self._tasks:
            await asyncio.wait(set(self._tasks), timeout=timeout_s)
