"""Models of what is not on the bench, and simulated stand-ins for the rigs.

Every model keeps SI units inside (W, N, m, s, rad/s, A, V); kW and kph appear only at the
edges (config files, cycle CSVs, printed tables). Each model is a small module with its
parameters as a frozen dataclass, its state as a dataclass and a pure step function.
"""

import logging

# A library logs, the application decides where it goes: without a handler of its own
# (the `idhil` command line configures one), nothing of this package's is printed.
logging.getLogger(__name__).addHandler(logging.NullHandler())
