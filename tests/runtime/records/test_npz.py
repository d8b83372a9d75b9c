"""Archives are written deflated, read back bit for bit by numpy's own np.load."""

import zipfile

import numpy as np

from idhil.runtime.records import npz


def test_an_archive_is_deflated_and_np_load_reads_it_back_exactly(tmp_path):
    rng = np.random.default_rng(3)
    arrays = {"t": np.round(np.arange(5000) * 0.01, 9), "P/sender": rng.normal(size=5000),
              "site/x/outputs": rng.normal(size=(5000, 3)).astype(np.float32),
              "w": np.zeros(5000), "names": np.array(["a", "bc"])}
    path = tmp_path / "a.npz"
    npz.save(path, arrays)
    with zipfile.ZipFile(path) as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_DEFLATED}
        stored = sum(i.file_size for i in z.infolist())
        assert sum(i.compress_size for i in z.infolist()) < 0.8 * stored
    with np.load(path) as back:
        assert sorted(back.files) == sorted(arrays)
        for k, a in arrays.items():
            assert back[k].dtype == a.dtype and np.array_equal(back[k], a)
    assert not path.with_name("a.npz.tmp").exists()
