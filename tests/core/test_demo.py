"""The embedded demo part: closed, in mm, the right size, the same every time."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from viewplan.demo import make_demo_part, write_demo_part
from viewplan.geometry.mesh import load_part, mesh_content_hash, prepare_part
from viewplan.geometry.refine import default_max_edge_mm, refine_mesh


def test_demo_part_is_a_closed_solid_in_mm():
    m = make_demo_part()
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert m.body_count == 1
    assert np.allclose(m.extents, [60.0, 12.0, 14.0])
    assert m.volume < np.prod(m.extents)  # holes and pocket cut away
    part = prepare_part(m)
    r = part.report
    assert (r["degenerate_faces_removed"], r["duplicate_faces_removed"], r["merged_vertices"]) == (0, 0, 0)
    assert r["warnings"] == [] and r["faces_out"] == len(m.faces)


def test_demo_part_is_deterministic():
    a, b = make_demo_part(), make_demo_part()
    assert a.vertices.tobytes() == b.vertices.tobytes() and a.faces.tobytes() == b.faces.tobytes()
    code = (
        "from viewplan.demo import make_demo_part as f; from viewplan.geometry.mesh import mesh_content_hash as h; "
        "m = f(); print(h(m.vertices, m.faces))"
    )
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert other == mesh_content_hash(a.vertices, a.faces)


@pytest.mark.parametrize("max_edge, lo, hi", [(2.0, 2_000, 9_000), (default_max_edge_mm(), 2_000, 7_000)])
def test_demo_part_size_after_refinement(max_edge, lo, hi):
    m = make_demo_part()
    out, info = refine_mesh(m, max_edge_mm=max_edge)
    assert out.is_watertight
    assert lo <= info["faces_after"] <= hi


@pytest.mark.parametrize("suffix", [".stl", ".ply"])
def test_demo_part_written_and_read_back(tmp_path, suffix):
    path = write_demo_part(tmp_path / f"demo{suffix}")
    part = load_part(path)
    m = make_demo_part()
    assert part.mesh.is_watertight
    assert part.mesh.volume == pytest.approx(m.volume, rel=1e-9)
    assert part.mesh.area == pytest.approx(m.area, rel=1e-9)
    assert part.report["faces_out"] == len(m.faces)
    with pytest.raises(ValueError, match="suffix"):
        write_demo_part(tmp_path / "demo")
