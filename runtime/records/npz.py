"""Writing .npz archives atomically, each member deflated at zlib's fastest level.

np.load reads them as it reads np.savez_compressed's. Level 1, because the simulated
signals' low mantissa bits look random: higher levels gain almost nothing on them and cost
several times the time (docs/decisions.md has the measurements), and the archives are
written by the campaign's background writer beside the next run. The size is also kept down
by recording site signals as float32 (`records.run_record`). The file is written beside its
target and renamed, so a reader never sees half an archive.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np


def save(path: Path, arrays: dict[str, np.ndarray]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        for name, arr in arrays.items():
            with z.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(arr), allow_pickle=False)
    os.replace(tmp, path)
