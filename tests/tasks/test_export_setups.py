"""Export per setup: setup_<k>/ files from one or several robot_tour artifacts."""

from pathlib import Path

import numpy as np

from tasks import store
from tasks.export import SETUP_FILES, export_files_task, setup_dir_name


def _b(text: str | bytes) -> np.ndarray:
    return np.frombuffer(text if isinstance(text, bytes) else text.encode(), dtype=np.uint8)


def _tour(run_dir: Path, k: int, *, script: bool = True, sheet: bytes | None = None) -> dict:
    arrays = {"program_json": _b(f'{{"setup": {k}}}\n'), "program_csv": _b(f"leg,setup\n0,{k}\n"),
              "program_script": _b(f"def p{k}():\nend\n" if script else "")}
    if sheet is not None:
        arrays["setup_sheet_png"] = _b(sheet)
    return store.write_artifact(run_dir, "robot_tour", f"setup{k}-{script}-{sheet is not None}", arrays)


def test_one_artifact_writes_setup_1_and_the_top_level(tmp_path):
    ref = _tour(tmp_path, 1)  # an artifact of before setup sheets: no setup_sheet_png array at all
    out = export_files_task.fn(str(tmp_path), None, None, ref)
    folder = tmp_path / setup_dir_name(1)
    assert (folder / "robot_program.json").read_text() == '{"setup": 1}\n'
    assert (folder / "program.script").read_text() == "def p1():\nend\n"
    assert not (folder / "setup_sheet.png").exists()
    for name in ("robot_program.json", "robot_program.csv", "program.script"):
        assert (tmp_path / name).read_bytes() == (folder / name).read_bytes()  # backward compatible
    (files,) = out["robot_setup_files"]
    assert files["setup"] == 1 and files["setup_sheet"] is None and files["robot_script"] == str(folder / "program.script")


def test_a_list_writes_every_setup_in_order(tmp_path):
    png = b"\x89PNG\r\n\x1a\nfake"
    refs = [_tour(tmp_path, 1, sheet=png), _tour(tmp_path, 2, sheet=b""), _tour(tmp_path, 3, script=False, sheet=png)]
    out = export_files_task.fn(str(tmp_path), None, None, refs)
    assert [f["setup"] for f in out["robot_setup_files"]] == [1, 2, 3]
    for k in (1, 2, 3):
        assert (tmp_path / f"setup_{k}" / "robot_program.csv").read_text() == f"leg,setup\n0,{k}\n"
    assert (tmp_path / "setup_1" / "setup_sheet.png").read_bytes() == png
    assert not (tmp_path / "setup_2" / "setup_sheet.png").exists()  # an empty array: no sheet
    assert (tmp_path / "setup_3" / "setup_sheet.png").read_bytes() == png
    assert not (tmp_path / "setup_3" / "program.script").exists()  # not a UR arm
    assert out["robot_setup_files"][2]["robot_script"] is None
    # the top level is the first setup's, and holds no sheet
    assert (tmp_path / "robot_program.json").read_text() == '{"setup": 1}\n'
    assert not (tmp_path / "setup_sheet.png").exists()


def test_a_later_plan_with_fewer_setups_leaves_no_stale_program(tmp_path):
    export_files_task.fn(str(tmp_path), None, None, [_tour(tmp_path, 1), _tour(tmp_path, 2, sheet=b"png")])
    (tmp_path / "setup_1" / "notes.txt").write_text("operator's")
    (tmp_path / "setup_2" / "notes.txt").write_text("operator's")
    export_files_task.fn(str(tmp_path), None, None, [_tour(tmp_path, 1, script=False)])
    assert not any((tmp_path / "setup_2" / name).exists() for name in SETUP_FILES)
    assert (tmp_path / "setup_2" / "notes.txt").is_file()  # not ours: kept, and so is the folder
    assert not (tmp_path / "setup_1" / "program.script").exists()
    assert (tmp_path / "setup_1" / "notes.txt").is_file()
    (tmp_path / "setup_2" / "notes.txt").unlink()
    export_files_task.fn(str(tmp_path), None, None, _tour(tmp_path, 1))
    assert not (tmp_path / "setup_2").exists()


def test_a_deleted_export_comes_back(tmp_path):
    ref = _tour(tmp_path, 1, sheet=b"png")
    export_files_task.fn(str(tmp_path), None, None, [ref])
    (tmp_path / "setup_1" / "setup_sheet.png").unlink()
    (tmp_path / "setup_1" / "robot_program.json").write_text("edited")
    export_files_task.fn(str(tmp_path), None, None, [ref])
    assert (tmp_path / "setup_1" / "setup_sheet.png").read_bytes() == b"png"
    assert (tmp_path / "setup_1" / "robot_program.json").read_text() == '{"setup": 1}\n'
    assert export_files_task.fn(str(tmp_path), None, None, []) == {}
