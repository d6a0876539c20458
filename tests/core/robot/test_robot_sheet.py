"""The setup sheet: a valid, deterministic PNG of the part on the table."""

import io
import zlib

import numpy as np
import pytest
import trimesh
from PIL import Image

from viewplan.robot.config import BoxConfig, RobotConfig, build_cell
from viewplan.robot.sheet import SHEET_DPI, SHEET_SIZE_IN, render_setup_sheet

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def cell():
    mesh = trimesh.creation.box(extents=(120, 80, 60))
    cfg = RobotConfig(model="ur5e", part_rpy_deg=(0.0, 0.0, 30.0),
                      keep_out=(BoxConfig(min_mm=(-100, 300, 0), max_mm=(100, 500, 400)),))
    return build_cell(cfg, mesh.vertices, mesh.faces)


def _chunks(png: bytes) -> list[tuple[bytes, bytes]]:
    """(type, data) of every PNG chunk, CRCs checked."""
    assert png[:8] == _PNG_SIGNATURE
    out, i = [], 8
    while i < len(png):
        n = int.from_bytes(png[i:i + 4], "big")
        kind, data, crc = png[i + 4:i + 8], png[i + 8:i + 8 + n], png[i + 8 + n:i + 12 + n]
        assert zlib.crc32(kind + data).to_bytes(4, "big") == crc
        out.append((kind, data))
        i += 12 + n
    return out


def test_sheet_is_a_valid_deterministic_png(cell):
    covered = np.zeros(len(cell.part_faces), bool)
    covered[::2] = True
    stops = np.array([[-450.0, 0.0, 200.0], [-400.0, 100.0, 150.0], [-500.0, -100.0, 150.0]])
    png = render_setup_sheet(cell, covered, title="box - setup 1 of 2", stop_positions_base_mm=stops)
    again = render_setup_sheet(cell, covered.copy(), title="box - setup 1 of 2", stop_positions_base_mm=stops.copy())
    assert png == again
    kinds = [k for k, _ in _chunks(png)]
    assert kinds[0] == b"IHDR" and kinds[-1] == b"IEND" and b"IDAT" in kinds
    assert b"tIME" not in kinds and b"Software" not in png  # no stamp that changes between runs
    image = Image.open(io.BytesIO(png))
    image.load()
    assert image.size == (int(SHEET_SIZE_IN[0] * SHEET_DPI), int(SHEET_SIZE_IN[1] * SHEET_DPI))
    # the coverage is drawn: the covered faces' green and the others' grey are both on the sheet
    rgb = np.asarray(image.convert("RGB")).reshape(-1, 3).astype(int)
    green = (np.abs(rgb - [41, 171, 79]) <= 3).all(axis=1).sum()
    grey = (np.abs(rgb - [184, 184, 184]) <= 3).all(axis=1).sum()
    assert green > 500 and grey > 500
    # a different coverage is a different picture
    assert render_setup_sheet(cell, ~covered, title="box - setup 1 of 2", stop_positions_base_mm=stops) != png


def test_sheet_without_stops_and_bad_input(cell):
    f = len(cell.part_faces)
    png = render_setup_sheet(cell, np.ones(f, bool), title="all covered")
    assert png[:8] == _PNG_SIGNATURE
    with pytest.raises(ValueError, match="covered_faces"):
        render_setup_sheet(cell, np.ones(f - 1, bool), title="x")
    with pytest.raises(ValueError, match="covered_faces"):
        render_setup_sheet(cell, np.ones(f), title="x")
    with pytest.raises(ValueError, match="stop_positions_base_mm"):
        render_setup_sheet(cell, np.ones(f, bool), title="x", stop_positions_base_mm=np.zeros((4, 2)))
