"""The setup sheet: a PNG an operator follows to place the part on the table for one setup.

Three steps, each a picture (`viewplan.robot.operator`):

1. Turn it over: the part as it lies in the previous setup (the first setup: as modelled,
   its own +Z up), seen from the side its resting faces then face, those faces blue: they go
   down on the table.
2. Place it: the part rendered in its resting pose from the operator's side (the side away
   from the arm's base) and from above (base x right, y up), the faces this setup adds in
   green, the table's line and the anchor (the bottom centre of the part's bounding box, what
   ``robot.part_position_mm`` places) marked, with an arrow towards the arm's base.
3. The cell in the arm's base frame (mm), from above (x-y) and from the side (x-z, looking
   along +y): the arm's base capsule with the base frame's +x and +y, the part's faces as
   ``cell.T_base_part`` places them (faces facing the viewer, far ones first; green what this
   setup adds, pale green what it measures again, grey the rest), its bounding box (dashed)
   and anchor, the table plane, keep-out boxes, the turntable's axis and the camera stops
   (numbered in visiting order when there are few).

A text block says the same in words: which of the part's own sides (or how many separate
contact areas) rests on the table, the anchor's position, what this setup adds (area and
share) and its stops, then the part's roll-pitch-yaw and bounding box for reference.

Matplotlib's Agg canvas is used directly (no pyplot, no global backend switch) and the
PNG carries no software or time stamp, so equal inputs give equal bytes.
"""

from __future__ import annotations

import io

import numpy as np

from viewplan.robot.collision import Cell, arm_capsules_mm, transform_points
from viewplan.robot.operator import OperatorViews, operator_views, resting_sentence
from viewplan.robot.program import setup_from_pose
from viewplan.views import project_orthographic

__all__ = ["render_setup_sheet", "SHEET_SIZE_IN", "SHEET_DPI"]

#: figure size, inches (width, height), and resolution: 1400 x 1200 pixels
SHEET_SIZE_IN = (14.0, 12.0)
SHEET_DPI = 100
#: stops drawn with their number at most (above it: dots only)
_MAX_LABELLED_STOPS = 60
_COVERED = (0.16, 0.67, 0.31, 1.0)
#: measured in this setup, but by an earlier setup too
_AGAIN = (0.66, 0.85, 0.68, 1.0)
#: side (pixels) of each rendered picture of the part
_PICTURE_PX = 420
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


def _text(cell: Cell, ov: OperatorViews, covered: np.ndarray, added: np.ndarray, added_area_mm2: float | None,
          area: np.ndarray, lo: np.ndarray, hi: np.ndarray, stops: np.ndarray | None, previous: str,
          turned: bool) -> str:
    """The sheet's words, one instruction or figure per line."""
    rpy = np.round(setup_from_pose(cell)[0], 2) + 0.0  # + 0.0: no "-0.00"
    own = np.asarray(cell.part_max_mm, float) - np.asarray(cell.part_min_mm, float)
    total = float(area.sum())
    gain = float(area[added].sum()) if added_area_mm2 is None else float(added_area_mm2)
    anchor, lo, hi = (np.round(np.asarray(x, float), 1) + 0.0 for x in (ov.anchor_mm, lo, hi))  # no "-0.0"
    n = 0 if stops is None else stops.shape[0]
    lines = [
        f"1. {'Turn it over' if turned else 'Set it down'} ({previous}): {resting_sentence(ov.resting)} "
        "(blue in picture 1).",
        f"2. Place it so: anchor (red +, bottom centre of the bounding box) at x = {anchor[0]:.1f}, "
        f"y = {anchor[1]:.1f}, z = {anchor[2]:.1f} mm in the arm's base frame; it lies as in pictures 2 and 3.",
        f"3. This setup adds {gain:.0f} mm^2 ({100.0 * gain / max(total, 1e-300):.1f} % of the part's surface, green); "
        f"in all it measures on {int(covered.sum())} of the part's {covered.size} faces, "
        f"from {n} camera stops" + ("" if stops is None else " (blue, numbered in visiting order)") + ".",
        "",
        f"robot: {cell.model.name}    table plane: "
        + ("none" if cell.table_z_mm is None else f"z = {cell.table_z_mm:.1f} mm")
        + f"    part rotation (roll, pitch, yaw about base x, y, z), for reference: ({rpy[0]:.2f}, {rpy[1]:.2f}, "
        f"{rpy[2]:.2f}) deg",
        f"bounding box in the base frame: {hi[0] - lo[0]:.1f} x {hi[1] - lo[1]:.1f} x {hi[2] - lo[2]:.1f} mm (x, y, z), "
        f"from ({lo[0]:.1f}, {lo[1]:.1f}, {lo[2]:.1f}) to ({hi[0]:.1f}, {hi[1]:.1f}, {hi[2]:.1f}) mm; "
        f"in its own frame {own[0]:.1f} x {own[1]:.1f} x {own[2]:.1f} mm",
    ]
    return "\n".join(lines)


def _picture(ax, image: np.ndarray, title: str) -> None:
    ax.imshow(image, interpolation="nearest")
    ax.set_title(title, fontsize=10)
    ax.set_xticks([])
    ax.set_yticks([])


def _mark_placed(ax, ov: OperatorViews, lo: np.ndarray, hi: np.ndarray, direction: np.ndarray, size_px: int,
                 above: bool) -> None:
    """On a picture of the placed part: from above the anchor and a compass towards the arm's base; from the
    side the table's near edge under the part and the anchor's place along it."""
    from matplotlib.patches import FancyArrow

    if above:
        anchor_px = project_orthographic(ov.anchor_mm[None], direction, lo, hi, size_px)[0]
        ax.plot([anchor_px[0]], [anchor_px[1]], marker="+", color="crimson", ms=16, mew=2.5, zorder=8)
        to_base = -np.array([ov.anchor_mm[0], ov.anchor_mm[1]])
        if np.linalg.norm(to_base) > 1e-9:
            d = to_base / np.linalg.norm(to_base) * 0.09 * size_px  # image x right = base x, image y down = -base y
            cx, cy = 0.13 * size_px, 0.87 * size_px
            ax.add_patch(FancyArrow(cx - d[0], cy + d[1], 2 * d[0], -2 * d[1], width=0.006 * size_px,
                                    head_width=0.03 * size_px, length_includes_head=True, color="k", zorder=6))
            ax.text(cx, cy - 0.11 * size_px, "to the arm base", fontsize=8, ha="center", va="bottom", zorder=6)
    else:
        horizontal = np.cross(direction, (0.0, 0.0, 1.0))
        horizontal /= max(float(np.linalg.norm(horizontal)), 1e-12)
        toward = ov.operator_direction / max(float(np.linalg.norm(ov.operator_direction)), 1e-12)
        depth = float(np.abs((hi - lo) @ toward)) / 2.0
        near = ov.anchor_mm + depth * toward  # the table under the part's near bottom edge
        left, right, mark = project_orthographic(np.array([near - 1e4 * horizontal, near + 1e4 * horizontal, near]),
                                                 direction, lo, hi, size_px)
        ax.plot([left[0], right[0]], [left[1], right[1]], color="saddlebrown", lw=2.5, zorder=2)
        ax.text(4, left[1] + 4 if left[0] < right[0] else right[1] + 4, "table", color="saddlebrown", fontsize=9,
                va="top", zorder=6)
        ax.plot([mark[0]], [mark[1] + 0.03 * size_px], marker="^", color="crimson", ms=9, zorder=8)
        ax.text(mark[0], mark[1] + 0.06 * size_px, "anchor (its x, y)", color="crimson", fontsize=8, ha="center",
                va="top", zorder=8)
    ax.set_xlim(-0.5, size_px - 0.5)
    ax.set_ylim(size_px - 0.5, -0.5)


def render_setup_sheet(cell: Cell, covered_faces: np.ndarray, *, title: str,
                       stop_positions_base_mm: np.ndarray | None = None,
                       previous_T_base_part: np.ndarray | None = None, previous_label: str | None = None,
                       added_faces: np.ndarray | None = None, added_area_mm2: float | None = None) -> bytes:
    """The setup sheet of one setup as PNG bytes (see the module docstring).

    Parameters
    ----------
    cell : Cell of this setup (its ``T_base_part`` places the part; needs the part mesh)
    covered_faces : (f,) bool, the faces this setup measures (f = ``cell.part_faces`` rows)
    title : str, the sheet's heading (e.g. "bunny - setup 2 of 3")
    stop_positions_base_mm : (n, 3) float, mm, base frame, the camera stops in visiting order, or None
    previous_T_base_part : (4, 4) float, mm, the previous setup's placement, or None: the part is turned
        over from its model's own orientation (the first setup)
    previous_label : str or None, how the first picture names where the part comes from ("as it lay in
        setup 1"); default from ``previous_T_base_part``
    added_faces : (f,) bool or None, the faces no earlier setup measures (green); None: ``covered_faces``
    added_area_mm2 : float or None, the area this setup adds (its text); None: the area of ``added_faces``

    Returns
    -------
    bytes : a PNG, 1400 x 1200 pixels; equal inputs give equal bytes
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    faces, covered, stops = _check(cell, covered_faces, stop_positions_base_mm)
    added = covered if added_faces is None else np.asarray(added_faces)
    if added.shape != covered.shape or added.dtype != bool:
        raise ValueError(f"added_faces must be ({faces.shape[0]},) bool, got {added.shape} {added.dtype}")
    T = np.asarray(cell.T_base_part, float)
    previous = np.eye(4) if previous_T_base_part is None else np.asarray(previous_T_base_part, float)
    if previous.shape != (4, 4) or not np.isfinite(previous).all():
        raise ValueError(f"previous_T_base_part must be (4, 4) finite, got {previous.shape}")
    if previous_label is None:
        previous_label = "from its model's orientation, +Z up" if previous_T_base_part is None else "from the last setup"
    vb = transform_points(T, np.asarray(cell.part_vertices_mm, float))  # (v, 3) mm, base frame
    tri = vb[faces]  # (f, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    colors = np.where(added[:, None], np.asarray(_COVERED),
                      np.where(covered[:, None], np.asarray(_AGAIN), np.asarray(_UNCOVERED)))  # (f, 4)
    lo, hi = vb.min(axis=0), vb.max(axis=0)
    ov = operator_views(cell.part_vertices_mm, faces, T, previous, covered_faces=added, size_px=_PICTURE_PX)
    anchor = ov.anchor_mm
    a, b = arm_capsules_mm(cell, np.zeros((1, cell.model.dof)))
    base_a, base_b, radius = a[0, 0], b[0, 0], cell.model.link_capsules[0].radius_m * 1000.0
    view_points = [vb, base_a[None] + [[-radius, -radius, 0]], base_b[None] + [[radius, radius, 0]]]
    view_points += [stops] if stops is not None and stops.size else []
    view_points += [np.asarray([box.min_mm, box.max_mm], float) for box in cell.boxes]
    view_points += [np.asarray([cell.turntable.point_mm], float)] if cell.turntable is not None else []

    fig = Figure(figsize=SHEET_SIZE_IN, dpi=SHEET_DPI)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 6, height_ratios=[1.5, 1.15, 0.5], left=0.05, right=0.98, top=0.93, bottom=0.02,
                            wspace=0.5, hspace=0.2)
    side_dir = ov.operator_direction + np.array([0.0, 0.0, 0.35])
    side_dir = side_dir / np.linalg.norm(side_dir)
    _picture(fig.add_subplot(grid[0, 0:2]), ov.turn,
             f"1. {'turn it over' if previous_T_base_part is not None else 'set it down'} ({previous_label}), seen "
             "from the side\nthe blue faces face: they go down on the table")
    ax = fig.add_subplot(grid[0, 2:4])
    _picture(ax, ov.side, "2. on the table, from the operator's side\n(looking towards the arm)")
    _mark_placed(ax, ov, lo, hi, side_dir, _PICTURE_PX, above=False)
    ax = fig.add_subplot(grid[0, 4:6])
    _picture(ax, ov.above, "3. on the table, from above\n(base x right, y up)")
    _mark_placed(ax, ov, lo, hi, np.array([0.0, 0.0, 1.0]), _PICTURE_PX, above=True)
    for col, (name, axes, toward) in enumerate((("the cell from above (x-y)", (0, 1), (0.0, 0.0, 1.0)),
                                                 ("the cell from the side, looking along +y (x-z)", (0, 2),
                                                  (0.0, -1.0, 0.0)))):
        ax = fig.add_subplot(grid[1, 3 * col:3 * col + 3])
        ax.set_title(name, fontsize=10)
        _draw_cell(ax, cell, axes, lo, hi)
        _draw_base(ax, base_a, base_b, radius, side=axes[1] == 2)
        _view_polygons(ax, tri, cross, colors, axes, np.asarray(toward))
        _draw_part_frame(ax, lo, hi, anchor, axes)
        _draw_stops(ax, stops, axes, numbered=axes[1] == 1)
        _limits(ax, np.concatenate(view_points), axes)
    text_ax = fig.add_subplot(grid[2, :])
    text_ax.axis("off")
    text_ax.text(0.0, 1.0, _text(cell, ov, covered, added, added_area_mm2, area, lo, hi, stops, previous_label,
                       previous_T_base_part is not None),
                 va="top", ha="left", fontsize=10, family="monospace", transform=text_ax.transAxes, wrap=True)
    fig.suptitle(title, fontsize=14, fontweight="bold")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=SHEET_DPI, metadata={"Software": None})
    return buf.getvalue()
