"""Writing .npz archives atomically, stored without compression.

Deflate gains little on simulated signals, whose low mantissa bits look random, and costs
more time than the simulation run it records (docs/decisions.md#npz-stored), so the members
are stored, as np.savez would; the size is kept down instead by recording site signals as
float32 (`records.run_record`). The file is written beside its target and renamed, so a
reader never sees half an archive.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np


def save(path: Path, arrays: dict[str, np.ndarray]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as z:
        for name, arr in arrays.items():
            with z.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(arr), allow_pickle=False)
    os.replace(tmp, path)
