"""Start a CAN process without python-can's optional MF4 logger.

python-can imports asammdf for its MF4 log format whenever asammdf is installed (python-can
issue #935), which adds about a second to the start of every process that imports `can`.
idhil's CAN channels never log MF4 through python-can (exports use asammdf directly, in
processes of their own), so a process that talks to rigs and never exports (a site, a
stand-in, a probe) tells Python that asammdf is absent before `can` is first imported.
"""

from __future__ import annotations

import sys


def spare_can_from_asammdf() -> None:
    """Call before the first `import can`; a no-op once either is loaded."""
    if "can" not in sys.modules and "asammdf" not in sys.modules:
        sys.modules["asammdf"] = None  # type: ignore[assignment]  # makes `import` fail
