"""The masks' PNGs: written once per masks artifact, not encoded again while the files are as written."""

from __future__ import annotations

import numpy as np

from tasks import export, store


def _masks(run_dir, key: str, flip: bool = False) -> dict:
    m = np.zeros((3, 6, 8), dtype=bool)
    m[:, 1:4, 2:6] = True
    if flip:
        m[0] = ~m[0]
    return store.write_artifact(run_dir, "masks", key, {"masks": m, "viewpoint_id": np.array([7, 3, 11]),
                                                        "stop": np.array([0, 1, 2])},
                                attrs={"intrinsics": {"fx": 10.0, "fy": 10.0, "cx": 4.0, "cy": 3.0}})


def test_a_rerun_from_the_same_masks_encodes_nothing_and_a_change_writes_them_again(tmp_path, monkeypatch):
    folder = tmp_path / "masks"
    ref = _masks(tmp_path, "a")
    names = export._write_masks(folder, ref)
    assert sorted(p.name for p in folder.iterdir()) == sorted([*names, "intrinsics.json"])  # the manifest is beside
    assert (tmp_path / export.MASKS_MANIFEST).is_file()
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in folder.iterdir()}

    encoded = []
    real_save = export.Image.Image.save
    monkeypatch.setattr(export.Image.Image, "save", lambda self, *a, **k: (encoded.append(1), real_save(self, *a, **k)))
    assert export._write_masks(folder, ref) == names and not encoded  # the same artifact, the files as written
    assert {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in folder.iterdir()} == before

    (folder / names[1]).unlink()  # a file gone: all are checked, the missing one comes back
    assert export._write_masks(folder, ref) == names and len(encoded) == 3
    assert (folder / names[1]).read_bytes() == before[names[1]][0]

    (folder / names[0]).write_bytes(b"edited")  # a file changed by hand: written again
    encoded.clear()
    export._write_masks(folder, ref)
    assert len(encoded) == 3 and (folder / names[0]).read_bytes() == before[names[0]][0]

    other = _masks(tmp_path, "b", flip=True)  # another artifact: its masks
    encoded.clear()
    export._write_masks(folder, other)
    assert len(encoded) == 3 and (folder / names[0]).read_bytes() != before[names[0]][0]


def test_masks_encoded_on_threads_are_the_files_of_one_thread(tmp_path, monkeypatch):
    from tasks import _files

    rng = np.random.default_rng(3)
    m = rng.random((9, 24, 32)) > 0.5
    ref = store.write_artifact(tmp_path, "masks", "t", {"masks": m, "viewpoint_id": np.arange(9) * 5,
                                                        "stop": np.arange(9)},
                               attrs={"intrinsics": {"fx": 10.0, "fy": 10.0, "cx": 16.0, "cy": 12.0}})
    monkeypatch.setattr(_files, "ENCODE_THREADS", 3)
    names = export._write_masks(tmp_path / "threads", ref)
    monkeypatch.setattr(_files, "ENCODE_THREADS", 1)
    assert export._write_masks(tmp_path / "one", ref) == names
    for name in names:  # each stop's own mask under its own name, in stop order
        assert (tmp_path / "threads" / name).read_bytes() == (tmp_path / "one" / name).read_bytes()
    assert len({(tmp_path / "one" / n).read_bytes() for n in names}) == 9


def test_encoded_keeps_the_items_order_whatever_finishes_first(monkeypatch):
    import time

    from tasks import _files

    monkeypatch.setattr(_files, "ENCODE_THREADS", 4)

    def slow_first(i: int) -> int:
        time.sleep(0.05 if i == 0 else 0.0)
        return i * i

    assert list(_files.encoded(slow_first, range(12))) == [i * i for i in range(12)]
    assert list(_files.encoded(slow_first, [])) == []
