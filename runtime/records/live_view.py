"""A site's live view: a Foxglove WebSocket server streaming the channels its recorder writes.

Opt-in (`realtime.live_ports`, `idhil run --live PORT`): the server runs for the life of the
site process, so an operator's connection outlasts runs; a run's recorder registers its
channels with it (`McapRecorder(live=...)`) and closes them at the end of the run, so Foxglove
sees them advertised while the run is under way and withdrawn after it. The messages are the
bytes the recorder wrote into its MCAP file, on the same topics with the same schemas.

The server is foxglove-sdk's (`pip install 'idhil[live]'`), on a context of its own rather
than the SDK's global one. It speaks Foxglove's WebSocket protocol under the subprotocol
"foxglove.sdk.v1" (`SUBPROTOCOL`) and only that: the handshake of a client offering only the
older name of the same protocol, "foxglove.websocket.v1", is refused with HTTP 400 by the SDK
before idhil sees it (docs/live-view.md lists which viewers offer which). Foxglove opens it
with "Open connection" -> Foxglove WebSocket -> ws://HOST:PORT. A message costs the step loop
little while nobody watches and much more once a client subscribes (bench/live.py,
docs/decisions.md#live-every), hence `realtime.live_every`. Nothing the live view does can end
a run: a failure to log is counted and logged once.
"""

from __future__ import annotations

import logging
from typing import Any

from idhil.runtime.config.toml import ConfigError

log = logging.getLogger(__name__)

INSTALL_HINT = "the live view needs foxglove-sdk: pip install 'idhil[live]'"
SUBPROTOCOL = "foxglove.sdk.v1"
REFUSED_SUBPROTOCOL = "foxglove.websocket.v1"


def how_to_open(url: str) -> str:
    """The line that tells an operator how to watch a live view at `url`, and with what."""
    return (f"{url} (Foxglove WebSocket, subprotocol {SUBPROTOCOL}: the Foxglove app, "
            "Open connection -> Foxglove WebSocket; a viewer offering only "
            f"{REFUSED_SUBPROTOCOL} gets HTTP 400, see docs/live-view.md)")


class LiveView:
    """One Foxglove WebSocket server on `host`:`port` (0: any free port, see `port`)."""

    def __init__(self, host: str, port: int, name: str) -> None:
        try:
            import foxglove
        except ImportError:
            raise ConfigError(INSTALL_HINT) from None
        self._foxglove = foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port,
                                                 context=self._context)
        except RuntimeError as exc:  # a port in use, a host that does not resolve
            raise ConfigError(f"live view on {host}:{port}: {exc}") from None
        self.host = host
        self.port: int = self._server.port
        self.failures = 0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def add_channel(self, topic: str, schema_name: str, schema: bytes) -> Any:
        fg = self._foxglove
        return fg.Channel(topic, schema=fg.Schema(name=schema_name, encoding="jsonschema",
                                                  data=schema),
                          message_encoding="json", context=self._context)

    def log(self, channel: Any, data: bytes, log_time_ns: int) -> None:
        try:
            channel.log(data, log_time=log_time_ns)
        except Exception as exc:  # the run goes on whatever the live view does
            self.failures += 1
            if self.failures == 1:
                log.warning("live view: a message was not sent (%s); counting further ones",
                            exc)

    def close_channel(self, channel: Any) -> None:
        channel.close()

    def stop(self) -> None:
        self._server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
