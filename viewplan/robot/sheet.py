"""The setup sheet: a PNG an operator follows to place the part on the table for one setup.

Two views of the cell in the arm's base frame (mm): from above (x-y) and from the side
(x-z, looking along +y).  The arm's base is its base capsule (a circle from above, a
rectangle from the side, labelled), with the base frame's +x and +y; the part's faces are
projected as ``cell.T_base_part`` places them (faces facing the viewer, far ones first),
the faces this setup covers in green, the rest grey; its bounding box (dashed) and its
anchor (the bottom centre of the bounding box, what ``robot.part_position_mm`` places);
the table plane, keep-out boxes, the turntable's axis and the camera stops (numbered in
visiting order when there are few).  A text block gives the part's roll-pitch-yaw, the
anchor's position, the bounding box's size and corners, and the area covered.

Matplotlib's Agg canvas is used directly (no pyplot, no global backend switch) and the
PNG carries no software or time stamp, so equal inputs give equal bytes.
"""

from __future__ import annotations

import io

import numpy as np

from viewplan.robot.collision import Cell, arm_capsules_mm, transform_points
from viewplan.robot.program import setup_from_pose

__all__ = ["render_setup_sheet", "SHEET_SIZE_IN", "SHEET_DPI"]

#: figure size, inches (width, height), and resolution: 1400 x 900 pixels
SHEET_SIZE_IN = (14.0, 9.0)
SHEET_DPI = 100
#: stops drawn with their number at most (above it: dots only)
_MAX_LABELLED_STOPS = 60
_COVERED = (0.16, 0.67, 0.31, 1.0)
_UNCOVERED = (0.72, 0.72, 0.72, 1.0)
_BASE = (0.35, 0.43, 0.55, 0.9)
_STOP = (0.12, 0.35, 0.85, 1.0)
_KEEP_OUT = (0.85, 0.2, 0.2, 0.25)


def _check(cell: Cell, covered_faces: np.ndarray, stops: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    if cell.part_vertices_mm is None or cell.part_faces is None:
        raise ValueError("the cell has no part mesh (part_vertices_mm / part_faces)")
    faces = np.asarray(cell.part_faces, np.int64)
    covered = np.asarray(covered_faces)
    if covered.shape != (faces.shape[0],) or covered.dtype != bool:
        raise ValueError(f"covered_faces must be ({faces.shape[0]},) bool, got {covered.shape} {covered.dtype}")
    if stops is not None:
        stops = np.asarray(stops, float)
        stops = np.zeros((0, 3)) if stops.size == 0 else stops
        if stops.ndim != 2 or stops.shape[1] != 3 or not np.isfinite(stops).all():
            raise ValueError(f"stop_positions_base_mm must be (n,3) finite, got {stops.shape}")
    return faces, covered, stops


def _view_polygons(ax, tri: np.ndarray, normal: np.ndarray, colors: np.ndarray, axes: tuple[int, int],
                   toward_viewer: np.ndarray) -> None:
    """Faces facing the viewer, projected on two base axes, far ones drawn first (painter's order).

    tri : (f, 3, 3) mm, base frame; normal : (f, 3); colors : (f, 4); toward_viewer : (3,)
    """
    from matplotlib.collections import PolyCollection

    facing = normal @ toward_viewer > 1e-9
    depth = tri[facing].mean(axis=1) @ toward_viewer  # larger = nearer the viewer
    order = np.flatnonzero(facing)[np.argsort(depth, kind="stable")]
    polys = tri[order][:, :, list(axes)]  # (g, 3, 2)
    ax.add_collection(PolyCollection(polys, facecolors=colors[order], edgecolors="none", antialiaseds=False,
                                     zorder=3))


def _draw_base(ax, a: np.ndarray, b: np.ndarray, radius: float, side: bool) -> None:
    """The arm's base capsule (ends a, b (3,) mm) and the base frame's axes."""
    from matplotlib.patches import Circle, FancyArrow, Rectangle

    if side:
        lo, hi = sorted((float(a[2]), float(b[2])))
        ax.add_patch(Rectangle((float(a[0]) - radius, lo), 2 * radius, hi - lo, color=_BASE, zorder=2))
        ax.annotate("arm base", (float(a[0]), hi), xytext=(0, 6), textcoords="offset points", ha="center", fontsize=9)
        return
    ax.add_patch(Circle((float(a[0]), float(a[1])), radius, color=_BASE, zorder=2))
    ax.annotate("arm base\n(origin)", (float(a[0]), float(a[1]) - radius), xytext=(0, -4), textcoords="offset points", ha="center",
                va="top", fontsize=9, zorder=6)
    length = 2.0 * radius
    for dx, dy, name, ha, va in ((length, 0.0, "+x", "left", "center"), (0.0, length, "+y", "center", "bottom")):
        ax.add_patch(FancyArrow(0.0, 0.0, dx, dy, width=radius * 0.06, head_width=radius * 0.25, length_includes_head=True,
                                color="k", zorder=6))
        ax.annotate(name, (dx, dy), xytext=(4 if dx else 0, 4 if dy else 0), textcoords="offset points", fontsize=9,
                    ha=ha, va=va, zorder=6)


def _draw_cell(ax, cell: Cell, axes: tuple[int, int], lo: np.ndarray, hi: np.ndarray) -> None:
    """Table plane (side view), keep-out boxes, turntable axis."""
    from matplotlib.patches import Rectangle

    i, j = axes
    if cell.table_z_mm is not None and j == 2:
        ax.axhline(float(cell.table_z_mm), color="saddlebrown", lw=2, zorder=1)
        ax.axhspan(float(lo[2]) - 1e4, float(cell.table_z_mm), color="burlywood", alpha=0.35, zorder=0)
    for box in cell.boxes:
        b0, b1 = np.asarray(box.min_mm, float), np.asarray(box.max_mm, float)
        ax.add_patch(Rectangle((b0[i], b0[j]), b1[i] - b0[i], b1[j] - b0[j], facecolor=_KEEP_OUT, edgecolor="darkred",
                               hatch="//", zorder=1))
        ax.text(b0[i], b1[j], f" keep out: {box.name}", fontsize=8, color="darkred", va="bottom", zorder=6)
    if cell.turntable is not None:
        p = np.asarray(cell.turntable.point_mm, float)
        ax.plot([p[i]], [p[j]], marker="x", color="purple", ms=10, mew=2, zorder=7)
        ax.annotate("turntable axis", (p[i], p[j]), xytext=(6, -12), textcoords="offset points", fontsize=8,
                    color="purple", zorder=7)


def _draw_part_frame(ax, lo: np.ndarray, hi: np.ndarray, anchor: np.ndarray, axes: tuple[int, int]) -> None:
    """The part's bounding box (dashed) and its anchor, in one view."""
    from matplotlib.patches import Rectangle

    i, j = axes
    ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], fill=False, ls="--", lw=1.2, ec="k", zorder=4))
    ax.plot([anchor[i]], [anchor[j]], marker="+", color="crimson", ms=14, mew=2, zorder=8)
    ax.annotate("anchor", (anchor[i], anchor[j]), xytext=(8, 8), textcoords="offset points", fontsize=9,
                color="crimson", zorder=8)


def _draw_stops(ax, stops: np.ndarray | None, axes: tuple[int, int], numbered: bool) -> None:
    if stops is None or stops.shape[0] == 0:
        return
    i, j = axes
    ax.scatter(stops[:, i], stops[:, j], s=14, color=_STOP, zorder=9, label="camera stops")
    if numbered and stops.shape[0] <= _MAX_LABELLED_STOPS:
        for k, p in enumerate(stops):
            ax.annotate(str(k), (p[i], p[j]), xytext=(3, 3), textcoords="offset points", fontsize=6, color=_STOP, zorder=9)


def _limits(ax, points: np.ndarray, axes: tuple[int, int]) -> None:
    """Equal aspect, the given points (m, 3) and a margin in view."""
    i, j = axes
    p = points[:, [i, j]]
    lo, hi = p.min(axis=0), p.max(axis=0)
    pad = 0.08 * float(max(hi - lo)) + 20.0
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, lw=0.4, alpha=0.5, zorder=0)
    names = "xyz"
    ax.set_xlabel(f"{names[i]} (mm, base frame)")
    ax.set_ylabel(f"{names[j]} (mm, base frame)")


def _text(cell: Cell, covered: np.ndarray, area: np.ndarray, lo: np.ndarray, hi: np.ndarray, anchor: np.ndarray,
          stops: np.ndarray | None) -> str:
    """The sheet's figures, one per line."""
    rpy = np.round(setup_from_pose(cell)[0], 2) + 0.0  # + 0.0: no "-0.00"
    own = np.asarray(cell.part_max_mm, float) - np.asarray(cell.part_min_mm, float)
    total = float(area.sum())
    got = float(area[covered].sum())
    lines = [
        f"robot: {cell.model.name}    table plane: "
        + ("none" if cell.table_z_mm is None else f"z = {cell.table_z_mm:.1f} mm"),
        f"part rotation (roll, pitch, yaw about base x, y, z): ({rpy[0]:.2f}, {rpy[1]:.2f}, {rpy[2]:.2f}) deg",
        f"anchor (bottom centre of the bounding box): x = {anchor[0]:.1f}, y = {anchor[1]:.1f}, z = {anchor[2]:.1f} mm",
        f"bounding box in the base frame: {hi[0] - lo[0]:.1f} x {hi[1] - lo[1]:.1f} x {hi[2] - lo[2]:.1f} mm (x, y, z), "
        f"from ({lo[0]:.1f}, {lo[1]:.1f}, {lo[2]:.1f}) to ({hi[0]:.1f}, {hi[1]:.1f}, {hi[2]:.1f}) mm",
        f"part size in its own frame: {own[0]:.1f} x {own[1]:.1f} x {own[2]:.1f} mm",
        f"this setup covers {int(covered.sum())} of {covered.size} faces, "
        f"{got:.0f} of {total:.0f} mm^2 ({100.0 * got / max(total, 1e-300):.1f} %): green covered, grey not",
        f"camera stops: {0 if stops is None else stops.shape[0]}" + ("" if stops is None else " (blue, numbered in visiting order)"),
    ]
    return "\n".join(lines)


def render_setup_sheet(cell: Cell, covered_faces: np.ndarray, *, title: str,
                       stop_positions_base_mm: np.ndarray | None = None) -> bytes:
    """The setup sheet of one setup as PNG bytes (see the module docstring).

    Parameters
    ----------
    cell : Cell of this setup (its ``T_base_part`` places the part; needs the part mesh)
    covered_faces : (f,) bool, the faces this setup covers (f = ``cell.part_faces`` rows)
    title : str, the sheet's heading (e.g. "bunny - setup 2 of 3")
    stop_positions_base_mm : (n, 3) float, mm, base frame, the camera stops in visiting order, or None

    Returns
    -------
    bytes : a PNG, 1400 x 900 pixels; equal inputs give equal bytes
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    faces, covered, stops = _check(cell, covered_faces, stop_positions_base_mm)
    T = np.asarray(cell.T_base_part, float)
    vb = transform_points(T, np.asarray(cell.part_vertices_mm, float))  # (v, 3) mm, base frame
    tri = vb[faces]  # (f, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    colors = np.where(covered[:, None], np.asarray(_COVERED), np.asarray(_UNCOVERED))  # (f, 4)
    lo, hi = vb.min(axis=0), vb.max(axis=0)
    anchor = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    a, b = arm_capsules_mm(cell, np.zeros((1, cell.model.dof)))
    base_a, base_b, radius = a[0, 0], b[0, 0], cell.model.link_capsules[0].radius_m * 1000.0
    view_points = [vb, base_a[None] + [[-radius, -radius, 0]], base_b[None] + [[radius, radius, 0]]]
    view_points += [stops] if stops is not None and stops.size else []
    view_points += [np.asarray([box.min_mm, box.max_mm], float) for box in cell.boxes]
    view_points += [np.asarray([cell.turntable.point_mm], float)] if cell.turntable is not None else []

    fig = Figure(figsize=SHEET_SIZE_IN, dpi=SHEET_DPI)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2, width_ratios=[1.0, 1.0], height_ratios=[3.2, 1.0], left=0.06, right=0.98,
                            top=0.92, bottom=0.04, wspace=0.18, hspace=0.22)
    for col, (name, axes, toward) in enumerate((("from above (x-y)", (0, 1), (0.0, 0.0, 1.0)),
                                                 ("from the side, looking along +y (x-z)", (0, 2), (0.0, -1.0, 0.0)))):
        ax = fig.add_subplot(grid[0, col])
        ax.set_title(name, fontsize=11)
        _draw_cell(ax, cell, axes, lo, hi)
        _draw_base(ax, base_a, base_b, radius, side=axes[1] == 2)
        _view_polygons(ax, tri, cross, colors, axes, np.asarray(toward))
        _draw_part_frame(ax, lo, hi, anchor, axes)
        _draw_stops(ax, stops, axes, numbered=axes[1] == 1)
        _limits(ax, np.concatenate(view_points), axes)
    text_ax = fig.add_subplot(grid[1, :])
    text_ax.axis("off")
    text_ax.text(0.0, 1.0, _text(cell, covered, area, lo, hi, anchor, stops), va="top", ha="left", fontsize=10,
                 family="monospace", transform=text_ax.transAxes)
    fig.suptitle(title, fontsize=14, fontweight="bold")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=SHEET_DPI, metadata={"Software": None})
    return buf.getvalue()
