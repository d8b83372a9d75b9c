"""The data plane: how coupling samples travel between sites, whichever carries them.

A data plane sends a site's encoded samples by signal name and hands every sample that
arrives for the site to the one receiver attached to it (the run under way), with its
arrival instant. Nothing is attached between runs: a sample then is counted and dropped by
the plane. Implementations: `InProcessPlane` (lockstep: one process, virtual time),
`mqtt_plane.MqttPlane` (through the broker) and `udp_plane.UdpPlane` (peer to peer).

Its lifecycle is the same for all: `open()` before the first sample (a UDP plane binds its
ports), `close()` after the last (or `async with plane:`); a plane that rides on the site's
broker session names the topics that session subscribes to (`subscriptions`) and takes its
messages from the session's reader (`dispatch`). A site process never asks which plane it
holds.
"""

from __future__ import annotations

from collections.abc import Callable
from types import TracebackType
from typing import TYPE_CHECKING, Protocol, Self

from idhil.runtime.links.scheduler import Scheduler

if TYPE_CHECKING:
    import aiomqtt

Deliver = Callable[[bytes, int], None]  # (payload, arrival instant in ns)


class DataPlane(Protocol):
    async def open(self) -> None:
        """Ready the plane (bind its ports); before the first sample is sent or received."""
        ...

    async def close(self) -> None:
        """Release what `open` took; nothing arrives after it."""
        ...

    async def __aenter__(self) -> Self: ...

    async def __aexit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None: ...

    def subscriptions(self) -> list[str]:
        """Broker topics the site's session subscribes to (QoS 0) for this plane; none for a
        plane that does not ride on the broker."""
        ...

    def dispatch(self, topic: aiomqtt.Topic, payload: bytes, arrival_ns: int) -> bool:
        """A message from the site's broker session: True if it belonged to the data plane
        (and was delivered if it is one of this site's), False if it is the site's own."""
        ...

    @property
    def refused(self) -> int:
        """Samples refused before anything read them (a UDP datagram whose tag did not
        check); counted from open()."""
        ...

    @property
    def unattached(self) -> int:
        """Samples that arrived while no run was attached."""
        ...

    def attach(self, deliver: Deliver) -> None:
        """Hand arriving samples to `deliver` from now on."""
        ...

    def detach(self) -> None: ...

    def send(self, signal: str, payload: bytes) -> None:
        """Send one sample now; never blocks, never raises (a sample that cannot go is
        lost, as on a cut link)."""
        ...

    async def drain(self, timeout_s: float) -> None:
        """Wait, at most timeout_s, for samples still on their way out."""
        ...


class Inbox:
    """The attach/detach half every data plane shares, and its count of samples that came
    when no run was attached."""

    def __init__(self) -> None:
        self._deliver: Deliver | None = None
        self.unattached = 0

    def attach(self, deliver: Deliver) -> None:
        self._deliver = deliver

    def detach(self) -> None:
        self._deliver = None

    def deliver(self, payload: bytes, arrival_ns: int) -> None:
        d = self._deliver
        if d is None:
            self.unattached += 1
        else:
            d(payload, arrival_ns)


class PlaneBase:
    """What every data plane shares: the inbox its samples go through, and the lifecycle,
    subscriptions and counters of a plane that needs none of its own (subclasses override
    what they do have)."""

    def __init__(self) -> None:
        self._inbox = Inbox()

    async def open(self) -> None:
        return None

    async def close(self) -> None:
        return None

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        await self.close()

    def subscriptions(self) -> list[str]:
        return []

    def dispatch(self, topic: aiomqtt.Topic, payload: bytes, arrival_ns: int) -> bool:
        return False

    @property
    def refused(self) -> int:
        return 0

    @property
    def unattached(self) -> int:
        return self._inbox.unattached

    def attach(self, deliver: Deliver) -> None:
        self._inbox.attach(deliver)

    def detach(self) -> None:
        self._inbox.detach()

    async def drain(self, timeout_s: float) -> None:
        return None


class InProcessPlane:
    """Every site in one process: a sample sent is delivered at once to the site that
    receives its signal, stamped with the scheduler's time (the emulated network in front of
    the plane has already delayed it)."""

    def __init__(self, scheduler: Scheduler, receiver_of: dict[str, str]) -> None:
        self._scheduler = scheduler
        self._receiver_of = receiver_of  # signal -> receiving site
        self.inboxes = {site: Inbox() for site in set(receiver_of.values())}

    def for_site(self, site: str) -> InProcessPort:
        return InProcessPort(self, site)

    def send(self, signal: str, payload: bytes) -> None:
        self.inboxes[self._receiver_of[signal]].deliver(payload, self._scheduler.now_ns())


class InProcessPort(PlaneBase):
    """One site's view of the in-process plane (a DataPlane)."""

    def __init__(self, plane: InProcessPlane, site: str) -> None:
        super().__init__()
        self._plane = plane
        self._inbox = plane.inboxes.get(site, Inbox())

    def send(self, signal: str, payload: bytes) -> None:
        self._plane.send(signal, payload)
