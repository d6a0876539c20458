"""Benchmark section: the integrator's own cell, an arm from its URDF with a fixture from a mesh.

    python -m bench.run --only cell          (or: python -m bench.cell)

The bunny (``bunny_45k.ply``, the study's camera) planned through the CLI (``viewplan plan``,
every setting the default but the ``[robot]`` section) in two cells:

* ``../shared/robots/ur_description/urdf/ur5_robot.urdf`` (UR5, CB3), base link ``base`` (the
  controller's frame), tip ``tool0``; a fixture in the part frame: a 10 mm plate under the part
  with two clamps beside it (:func:`make_fixture`, written as an STL), the part on the plate
  (its bottom centre at (-450, 0, 10) mm);
* the built-in UR5e with the same fixture and placement, for comparison.

Printed per cell: measured area with setups beside the tool-limited bound (any setup), setups
used, cycle time per setup, the reach time; then the independent check of the URDF cell's
programs: every stop and every executed leg (straight joint moves between the program's
waypoints, at the planner's motion resolution) with the real collision meshes of the links
(posed by yourdfpy's forward kinematics, not viewplan's), the camera body (a capsule mesh), the
fixture and the part (placed from each setup's ``T_base_part_mm``) and the table (a slab below
z = 0), tested by python-fcl through trimesh's CollisionManager: any link, the camera body or an
object within the clearance of the part, the table, a cell object or a link two or more joints
away is counted.  It shares no code with the planner's validity checker.  Times are wall-clock
on this machine (2 cores, shared with other work).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench.robot import run_cell_case

__all__ = ["make_fixture", "check_programs", "run_section", "format_table"]

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
PART = SHARED / "parts" / "bunny_45k.ply"
UR5_URDF = SHARED / "robots" / "ur_description" / "urdf" / "ur5_robot.urdf"
#: where the part's bottom centre sits (mm, base frame): on the 10 mm plate
PART_POSITION_MM = (-450.0, 0.0, 10.0)
PLATE_MM = 10.0


def make_fixture(part_vertices_mm: np.ndarray):
    """A plate under the part's footprint (+30 mm each side, 10 mm thick) and two clamps beside it (part frame)."""
    import trimesh

    lo, hi = part_vertices_mm.min(axis=0), part_vertices_mm.max(axis=0)
    c = (lo + hi) / 2
    plate = trimesh.creation.box(extents=(hi[0] - lo[0] + 60, hi[1] - lo[1] + 60, PLATE_MM))
    plate.apply_translation((c[0], c[1], lo[2] - PLATE_MM / 2))
    pieces = [plate]
    for x in (lo[0] - 15.0, hi[0] + 15.0):  # clamps 15 mm outside the footprint, 30 mm tall
        clamp = trimesh.creation.box(extents=(20.0, 40.0, 30.0))
        clamp.apply_translation((x, c[1], lo[2] + 15.0))
        pieces.append(clamp)
    return trimesh.util.concatenate(pieces)


def _interpolate(waypoints: np.ndarray, resolution_deg: float) -> np.ndarray:
    out = [waypoints[:1]]
    step = math.radians(resolution_deg)
    for q0, q1 in zip(waypoints[:-1], waypoints[1:]):
        n = max(1, int(math.ceil(np.max(np.abs(q1 - q0)) / step - 1e-12)))
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        out.append(q0 + (q1 - q0) * t)
    return np.concatenate(out)


def _programs(run_dir: Path) -> list[dict]:
    folders = sorted(run_dir.glob("setup_*"))
    paths = [f / "robot_program.json" for f in folders] if folders else [run_dir / "robot_program.json"]
    return [json.loads(p.read_text()) for p in paths if p.is_file()]


def check_programs(run_dir: str | Path, urdf: Path, fixture, part_mesh, *, body_radius_mm=25.0, clearance_mm=0.0,
                   resolution_deg=1.0) -> dict:
    """Count stops and executed legs whose meshes come within ``clearance_mm`` of anything (see the module)."""
    import trimesh
    import yourdfpy

    handler = lambda fname: fname.replace("package://example-robot-data/robots/", str(SHARED / "robots") + "/")  # noqa: E731
    arm = yourdfpy.URDF.load(str(urdf), load_meshes=False, build_scene_graph=True, load_collision_meshes=True,
                             build_collision_scene_graph=True, filename_handler=handler)
    scene = arm.collision_scene
    link_of = {n: scene.graph.transforms.parents.get(n, n) for n in scene.graph.nodes_geometry}
    chain = ["base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link",
             "wrist_3_link"]
    geoms = {link_of[n]: scene.geometry[scene.graph[n][1]] for n in scene.graph.nodes_geometry if link_of[n] in chain}
    m2mm = np.diag([1000.0, 1000.0, 1000.0, 1.0])
    stops_bad, legs_bad, legs, stops, states, first = 0, 0, 0, 0, 0, ""
    for prog in _programs(Path(run_dir)):
        T_base_part = np.asarray(prog["T_base_part_mm"])
        T_flange_cam = np.asarray(prog["robot"]["T_flange_cam_mm"])
        world = trimesh.collision.CollisionManager()
        world.add_object("part", part_mesh, transform=T_base_part)
        world.add_object("fixture", fixture, transform=T_base_part)
        world.add_object("table", trimesh.creation.box(extents=(6000, 6000, 100)), transform=_tz(-50.0 - clearance_mm))
        body_len = float(np.linalg.norm(T_flange_cam[:3, 3])) - body_radius_mm  # flange to 25 mm behind the centre
        body = trimesh.creation.capsule(height=max(body_len, 1e-3), radius=body_radius_mm + clearance_mm)
        moving = trimesh.collision.CollisionManager()  # built once; each state only moves its objects
        for ln, g in geoms.items():
            moving.add_object(ln, _mm(g, clearance_mm))
        moving.add_object("camera_body", body)

        def bad(q) -> str:
            arm.update_cfg(q)
            for ln in geoms:
                moving.set_transform(ln, m2mm @ arm.get_transform(ln, "base") @ np.linalg.inv(m2mm))
            T_base_flange = m2mm @ arm.get_transform("tool0", "base") @ np.linalg.inv(m2mm)
            moving.set_transform("camera_body", T_base_flange @ _tz(body_len / 2))
            hit, names = world.in_collision_other(moving, return_names=True)
            names = {(a, b) for a, b in names if not (b in ("base_link", "shoulder_link") and a == "table")}
            if names:
                return ", ".join(sorted(f"{b}-{a}" for a, b in names))
            _, pairs = moving.in_collision_internal(return_names=True)
            far = [(a, b) for a, b in pairs if _apart(a, b, chain)]
            return ", ".join(sorted(f"{a}-{b}" for a, b in far))

        for s in prog["stops"]:
            stops += 1
            why = bad(np.asarray(s["joints_rad"]))
            stops_bad += bool(why)
            first = first or (f"stop {s['stop']}: {why}" if why else "")
        for leg in [s.get("leg") for s in prog["stops"]] + [prog.get("closing_leg")]:
            if not leg or not leg.get("executable", True) or not leg.get("waypoints_rad"):
                continue
            legs += 1
            qs = _interpolate(np.asarray(leg["waypoints_rad"]), resolution_deg)
            states += qs.shape[0]
            whys = [w for w in (bad(q) for q in qs) if w]
            legs_bad += bool(whys)
            first = first or (f"leg: {whys[0]}" if whys else "")
    return {"stops": stops, "stops_bad": stops_bad, "legs": legs, "legs_bad": legs_bad, "states": states, "first": first}


def _tz(z: float) -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = z
    return T


def _mm(mesh, clearance_mm: float):
    """A link mesh in mm (the URDF's are in m), grown by the clearance along its vertex normals."""
    m = mesh.copy()
    m.apply_scale(1000.0)
    if clearance_mm > 0:
        m.vertices = m.vertices + m.vertex_normals * clearance_mm
    return m


def _apart(a: str, b: str, chain: list[str]) -> bool:
    """Two moving bodies two or more joints apart (the camera body sits on wrist 3)."""
    idx = {n: i for i, n in enumerate(chain)}
    idx["camera_body"] = len(chain)
    return abs(idx[a] - idx[b]) >= 2 and {a, b} != {"camera_body", "wrist_2_link"}


def format_table(rows: list[dict], check: dict | None) -> str:
    """Both cells side by side, the independent check, the targets."""
    w = 34
    lines = [f"{'':46s}" + "".join(f"{r['case']:>{w}s}" for r in rows)]

    def add(name, fn):
        lines.append(f"{name:46s}" + "".join(f"{('-' if 'error' in r else fn(r)):>{w}s}" for r in rows))

    add("measured area with setups (%)", lambda r: f"{r['setups_pct']:.2f}")
    add("  tool-limited bound, any setup (%)", lambda r: f"{r['tool_any_pct']:.2f}")
    add("  share of the bound (%)", lambda r: f"{100 * r['setups_pct'] / max(r['tool_any_pct'], 1e-9):.1f}")
    add("first setup / its bound on this table (%)", lambda r: f"{r['one_setup_pct']:.1f} / {r['tool_table_pct']:.1f}")
    add("setups used", lambda r: f"{max(1, len(r['setups']))}")
    add("viewpoints per setup", lambda r: " + ".join(str(x["viewpoints"]) for x in r["setups"]) or "-")
    add("cycle time per setup (s)", lambda r: " + ".join(f"{x['cycle_time_s']:.0f}" for x in r["setups"]) or "-")
    add("legs that could not be planned", lambda r: f"{r['unplannable']}")
    add("reach time (s)", lambda r: f"{r['reach_s']:.2f}")
    add("whole plan, wall (s)", lambda r: f"{r['wall_s']:.0f}")
    for r in rows:
        if "error" in r:
            lines.append(f"{r['case']}: failed: {r['error']}")
    ok = [r for r in rows if "error" not in r]
    if len(ok) == 2:
        u, b = ok
        share = 100 * u["setups_pct"] / max(u["tool_any_pct"], 1e-9)
        lines.append(f"target: URDF cell >= 99 % of its tool-limited bound: {share:.1f} % -> {'met' if share >= 99 else 'MISSED'}")
        ratio = u["reach_s"] / max(b["reach_s"], 1e-9)
        lines.append(f"target: reach within 2x the built-in model's: {ratio:.2f}x -> {'met' if ratio <= 2 else 'MISSED'}")
    if check is not None:
        lines.append(f"independent mesh check (python-fcl, yourdfpy FK) of the URDF cell: {check['stops_bad']} of "
                     f"{check['stops']} stops and {check['legs_bad']} of {check['legs']} executed legs "
                     f"({check['states']} states at 1 deg) in contact"
                     + (f"; first: {check['first']}" if check["first"] else ""))
        met = check["stops_bad"] == 0 and check["legs_bad"] == 0
        lines.append(f"target: 0 stops and 0 legs in contact -> {'met' if met else 'MISSED'}")
    return "\n".join(lines)


def run_section(out: str | Path) -> dict:
    """Plan both cells, check the URDF cell's programs, print the table."""
    import trimesh

    out = Path(out)
    if not (PART.is_file() and UR5_URDF.is_file()):
        print(f"skipping the cell section: {PART} or {UR5_URDF} not found", file=sys.stderr)
        return {}
    part = trimesh.load(str(PART), force="mesh")
    fixture = make_fixture(np.asarray(part.vertices))
    out.mkdir(parents=True, exist_ok=True)
    fixture_path = out / "fixture_plate_two_clamps.stl"
    fixture.export(fixture_path)
    objects = [{"name": "fixture", "mesh": str(fixture_path), "frame": "part"}]
    place = {"part_position_mm": list(PART_POSITION_MM), "table_z_mm": 0.0}
    rows = []
    for label, robot in (("UR5 from its URDF", {"urdf": str(UR5_URDF), "base_link": "base", "tip_link": "tool0", **place}),
                         ("built-in UR5e", {"model": "ur5e", **place})):
        print(f"  {label} (viewplan plan, defaults) ...", flush=True)
        rows.append(run_cell_case(label, PART, robot, out / label.replace(" ", "_"), objects=objects))
    check = None
    if "error" not in rows[0]:
        print("  independent mesh check of the URDF cell's programs ...", flush=True)
        from viewplan.geometry.mesh import load_part

        loaded = load_part(str(PART)).mesh  # the part as the plan read it (mm)
        check = check_programs(rows[0]["run_dir"], UR5_URDF, fixture, loaded)
    print("== The integrator's own cell: an arm from its URDF, a fixture from its mesh (defaults otherwise) ==")
    print(format_table(rows, check))
    print(flush=True)
    return {"rows": rows, "check": check}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.cell", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None, help="output folder (default: a temporary folder)")
    args = ap.parse_args(argv)
    run_section(args.out or tempfile.mkdtemp(prefix="viewplan-bench-cell-"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
