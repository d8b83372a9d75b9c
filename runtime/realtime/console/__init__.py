"""The operator console: the campaign in a browser (`idhil campaign --realtime --console`).

    address   [ADDR:]PORT as given on the command line
    access    the operator's token, sessions, the checks every action request passes
    rules     which action the campaign takes now, and why not (the page's buttons, the API)
    snapshot  what the page shows, read from the coordinator
    actions   an action, carried out through the Operator's prompts or the coordinator's
              own broker session (the operator's MQTT identity)
    app       the aiohttp application and server; static/ the page (no build step, no CDN)
"""
