"""How bytes reach a rig: transports opened by URL, protocol codecs, device drivers.

Transports (`idhil.bridges.transports`): `stream` (TCP and serial byte streams), `can` (CAN
channels on python-can buses, and socketcand through `socketcand_client`), `socketcand_server`
(in-process CAN hubs served over TCP). Codecs (`idhil.bridges.codecs`): `ak_telegram`,
`scpi_line`, `can_codec` with the DBC files in `bridges/dbc/`. Drivers
(`idhil.bridges.devices`): `dyno` (test-bed controller) and `cycler` (battery cycler). Errors:
one family under `idhil.bridges.errors.BridgeError`.

This package imports no other package of the project. SI units inside (A, V, W, N m, rad/s,
s); device units (rpm) only where a protocol speaks them.
"""
