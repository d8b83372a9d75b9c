"""How bytes reach a rig: transports opened by URL, protocol codecs, device drivers.

Transports: `bridges.stream` (TCP and serial byte streams), `bridges.can` (CAN channels on
python-can buses, and socketcand through `bridges.socketcand_client`),
`bridges.socketcand_server` (in-process CAN hubs served over TCP). Codecs:
`bridges.ak_telegram`, `bridges.scpi_line`, `bridges.can_codec` with the DBC files in
`bridges/dbc/`. Drivers: `bridges.dyno` (test-bed controller) and `bridges.cycler` (battery
cycler). Errors: one family under `bridges.errors.BridgeError`.

This package imports no other package of the project. SI units inside (A, V, W, N m, rad/s,
s); device units (rpm) only where a protocol speaks them.
"""

import logging

# A library logs, the application decides where it goes: without a handler of its own
# (the `idhil` command line configures one), nothing of this package's is printed.
logging.getLogger(__name__).addHandler(logging.NullHandler())
