"""Task: ``report.html``, the plan as one self-contained document for the customer and the auditor.

One file, images inline as data URIs, no script, no network, no absolute path of the machine
that made it (a run folder copied to a USB stick opens anywhere): the part and its source
hash, the settings that differ from the defaults, the plan's figures (read from
``summary.json``'s values, each tagged ``data-key`` / ``data-value`` so a reader or a test can
check them against it), the coverage map from six directions, the coverage-cost curve, per
setup its sheet (with what rests on the table in words), cycle time and stops in visiting order
with thumbnails of each view and mask,
the diagnosis of every unmeasured region with a picture of where it is and what would help,
and the lineage (every artifact's content hash) with how to audit it.  The stops sit in
closed ``<details>`` sections of small JPEG thumbnails, so a plan of 1,000 stops stays a few
megabytes that a browser opens in seconds.

Not a cached stage: it runs at the end of every plan and also writes each stop's view as
``views/stop<i>_vp<id>.png`` (a further setup k's as ``setup_<k>/views/...``), named as its mask in
``masks/``; but a rerun made from the same
inputs (every figure, artifact and setting, and this code) finds ``.report.json`` naming them
and every file it wrote still there, and writes nothing.
"""

from __future__ import annotations

import base64
import html
import io
import json
import time
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
from prefect import task

from tasks import store
from tasks._files import encoded
from tasks._io import load_mesh, load_reduced, load_scene
from tasks._prefect import stage_code_version
from tasks.curve import curve_table_lines
from tasks.export import mask_png_name, setup_dir_name
from tasks.report import atomic_write_text
from tasks.views import view_png_name
from viewplan.config import PlanConfig
from viewplan.views import SIX_DIRECTIONS, project_orthographic, render_part_orthographic

__all__ = ["REPORT_NAME", "write_report", "write_report_task", "publish_report_task", "figure_text", "changed_settings",
           "refs_from_lineage", "rewrite_report"]

REPORT_NAME = "report.html"
#: what the report was last written from (a digest of its inputs) and the files it wrote, in the run folder
REPORT_MANIFEST = ".report.json"
#: thumbnail's longer side (pixels) of a stop's view and mask in the report
THUMB_PX = 112
#: side (pixels) of a coverage-map or diagnosis picture
MAP_PX = 220
MEASURED_RGB, UNMEASURED_RGB, UNMEASURABLE_RGB, REGION_RGB = (70, 180, 90), (235, 170, 40), (215, 50, 50), (230, 30, 160)

#: summary.json keys shown as the plan's figures, with their labels (shown when present)
FIGURES: tuple[tuple[str, str], ...] = (
    ("faces", "faces of the part"), ("area_mm2", "surface area (mm²)"), ("candidates", "candidate viewpoints"),
    ("valid_viewpoints", "valid viewpoints"), ("measurable_area_fraction", "measurable share of the surface"),
    ("selection_method", "selection used"), ("selected_count", "selected viewpoints"),
    ("lower_bound", "lower bound (proven)"), ("target_area_fraction", "target share of the measurable area"),
    ("selection_missing_area_mm2", "measurable area left unseen (mm²)"), ("tour_length_mm", "tour length (mm)"),
    ("toolpath_length_mm", "tool path length (mm)"), ("detour_legs", "legs with a detour"), ("masks", "masks"),
    ("uncovered_area_fraction", "unmeasured share of the surface"),
)

_STYLE = """
body{font-family:system-ui,Segoe UI,Helvetica,Arial,sans-serif;margin:24px;color:#222;max-width:1200px}
h1{font-size:22px}h2{font-size:18px;border-bottom:1px solid #ccc;padding-bottom:4px;margin-top:28px}
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ddd;padding:3px 8px;text-align:left}
th{background:#f3f3f3}code{font-size:12px}.grid{display:flex;flex-wrap:wrap;gap:8px}
figure{margin:0;text-align:center;font-size:12px}.stop{display:inline-block;margin:3px;font-size:11px;text-align:center}
.key span{display:inline-block;width:12px;height:12px;margin:0 4px 0 10px;vertical-align:middle}
details{margin:6px 0}summary{cursor:pointer;font-weight:600}pre{font-size:12px;background:#f7f7f7;padding:8px}
"""


def figure_text(value: Any) -> str:
    """How the report writes one figure of ``summary.json`` (fractions as they are, not rounded away)."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        return f"{value:,.6g}"
    return str(value)


def _figure(key: str, value: Any, tag: str = "td") -> str:
    data = html.escape(json.dumps(value), quote=True)
    return f'<{tag} data-key="{html.escape(key)}" data-value="{data}">{html.escape(figure_text(value))}</{tag}>'


def _uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _png(rgb: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    # zlib's fastest level: the views are a few hundred pixels, and encoding dominated a large plan's report
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _thumb(img: np.ndarray, *, jpeg: bool) -> str:
    from PIL import Image

    im = Image.fromarray(np.ascontiguousarray(img))
    im.thumbnail((THUMB_PX, THUMB_PX))
    buf = io.BytesIO()
    if jpeg:
        im.convert("RGB").save(buf, format="JPEG", quality=80)
        return _uri(buf.getvalue(), "image/jpeg")
    im.save(buf, format="PNG")
    return _uri(buf.getvalue(), "image/png")


def _img(uri: str, alt: str, *, lazy: bool = False, width: int | None = None) -> str:
    extra = ' loading="lazy"' if lazy else ""
    size = f' width="{width}"' if width else ""
    return f'<img src="{uri}" alt="{html.escape(alt)}"{size}{extra}>'


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = list(v) if isinstance(v, tuple) else v
    return out


def changed_settings(config: PlanConfig) -> list[tuple[str, Any, Any]]:
    """(setting, value, default) for every setting that differs from the defaults, sorted by name."""
    have, default = _flatten(config.model_dump(mode="json")), _flatten(PlanConfig().model_dump(mode="json"))
    return [(k, have[k], default.get(k)) for k in sorted(have) if have[k] != default.get(k)]


def _portable(value: Any) -> Any:
    """A setting's value without the folders of this machine (a path keeps its file name)."""
    if isinstance(value, str) and (value.startswith("/") or value[1:3] in (":\\", ":/")):
        return Path(value).name
    return value


def _face_state(refs: Mapping[str, Any]) -> np.ndarray:
    """(f,) uint8 per face of the part: 0 measured by the plan, 1 measurable but left (a partial
    plan), 2 measured by no candidate."""
    from tasks.selection import read_face_unit
    from viewplan.selection.greedy import coverage_counts

    red = load_reduced(refs["visibility"])
    selected = store.read_artifact(refs["selection"], ["selected_index"])["selected_index"].astype(np.int64)
    counts = red.face_counts(coverage_counts(red.matrix, selected))
    measurable = red.face_element >= 0
    unit = read_face_unit(refs["visibility"])
    if unit is not None:
        counts, measurable = counts[unit], measurable[unit]
    return np.where(counts > 0, 0, np.where(measurable, 1, 2)).astype(np.uint8)


def _coverage_map(mesh, scene, state: np.ndarray) -> str:
    """Six orthographic views of the part coloured by `_face_state`, with a key."""
    colours = np.array([MEASURED_RGB, UNMEASURED_RGB, UNMEASURABLE_RGB], dtype=np.uint8)[state]
    lo, hi = mesh.bounds
    cells = []
    for name, d in SIX_DIRECTIONS.items():
        rgb = render_part_orthographic(scene, colours, mesh.face_normals, d, lo, hi, size_px=MAP_PX)
        cells.append(f"<figure>{_img(_uri(_png(rgb), 'image/png'), 'coverage seen from ' + name)}"
                     f"<figcaption>from {name}</figcaption></figure>")
    area = np.asarray(mesh.area_faces)
    share = [100.0 * area[state == s].sum() / area.sum() for s in range(3)]
    key = (f'<p class="key"><span style="background:rgb{MEASURED_RGB}"></span>measured {share[0]:.2f} %'
           f'<span style="background:rgb{UNMEASURED_RGB}"></span>measurable, not measured by this plan {share[1]:.2f} %'
           f'<span style="background:rgb{UNMEASURABLE_RGB}"></span>measured by no candidate {share[2]:.2f} %</p>')
    return f"<h2>Coverage map</h2>{key}<div class='grid'>{''.join(cells)}</div>"


def _curve_png(rows: list[dict]) -> bytes:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    x = [100 * r["target_area_fraction"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(x, [r["viewpoints"] for r in rows], "o-", label="viewpoints (smallest partial cover)")
    ax.plot(x, [r["lower_bound"] for r in rows], "v--", label="lower bound (proven)")
    if any(r.get("plan_stops") is not None for r in rows):
        ax.plot(x, [r.get("plan_stops") for r in rows], "s:", label="this plan's stops needed")
    ax.set_xlabel("share of the measurable area (%)")
    ax.set_ylabel("viewpoints")
    ax.grid(alpha=0.3)
    cycles = [r.get("cycle_time_s") for r in rows]
    if all(c is not None for c in cycles):
        ax2 = ax.twinx()
        ax2.plot(x, cycles, "d-", color="tab:red", alpha=0.6, label="cycle time (s, estimated)")
        ax2.set_ylabel("cycle time (s)")
    ax.legend(loc="upper left", fontsize=8)
    fig.subplots_adjust(left=0.1, right=0.88, bottom=0.15, top=0.95)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def _curve_section(summary: Mapping[str, Any], run_dir: Path) -> str:
    rows = summary.get("coverage_curve") or []
    if not rows:
        return ""
    png = _curve_png(rows)
    (run_dir / "plots").mkdir(parents=True, exist_ok=True)
    (run_dir / "plots" / "coverage_curve.png").write_bytes(png)
    cols = ("target_area_fraction", "viewpoints", "lower_bound", "gap", "measured_area_fraction", "plan_stops",
            "tour_length_mm", "cycle_time_s", "method")
    head = "".join(f"<th>{c}</th>" for c in cols)
    body = "".join("<tr>" + "".join(_figure(f"coverage_curve.{i}.{c}", r.get(c)) for c in cols) + "</tr>"
                   for i, r in enumerate(rows))
    return ("<h2>Coverage-cost curve</h2><p>Per share of the measurable area: the fewest viewpoints found that "
            "measure it (a partial cover over every selection method's cover and Method 1 on all candidates), "
            "the proven lower bound (a Lagrangian relaxation of the partial cover; at 100 % the plan's own), "
            "how many of this plan's stops reach it, and their tour length and the arm's cycle time "
            "(estimated from the plan's tour over those stops).</p>"
            f"{_img(_uri(png, 'image/png'), 'coverage-cost curve')}<table><tr>{head}</tr>{body}</table>"
            f"<pre>{html.escape(chr(10).join(curve_table_lines(rows)))}</pre>")


def _write_view_pngs(folder: Path, views_ref: Mapping[str, Any], views: np.ndarray, ids: np.ndarray) -> None:
    """Each stop's view in ``folder`` (a run's ``views/``, or a further setup's ``setup_<k>/views/``) under its
    mask's name; views of stops no longer in the plan are removed.  A record of the views' content hash
    (``.views``) skips the writing when every file is there already."""
    folder.mkdir(parents=True, exist_ok=True)
    names = [view_png_name(stop, int(vid)) for stop, vid in enumerate(ids)]
    record = folder / ".views"
    if record.is_file() and record.read_text() == views_ref["hash"] and all((folder / n).is_file() for n in names):
        return
    record.unlink(missing_ok=True)
    wanted = set()
    for name, png in zip(names, encoded(_png, views)):
        wanted.add(name)
        tmp = folder / f".{name}.tmp"
        tmp.write_bytes(png)
        tmp.replace(folder / name)
    for old in folder.glob("stop*_vp*.png"):
        if old.name not in wanted:
            old.unlink()
    record.write_text(views_ref["hash"])


def _stops_html(masks_ref: Mapping[str, Any] | None, views_ref: Mapping[str, Any] | None, run_dir: Path,
                folder: str = "") -> str:
    """One setup's camera stops in visiting order: thumbnails of each view and mask (closed section).

    ``folder`` is where that setup's ``masks/`` and ``views/`` are in the run folder ("" for the first
    setup's, ``setup_<k>`` for a further one's); the views' PNG files are written there."""
    if masks_ref is None:
        return ""
    m = store.read_artifact(masks_ref, ["masks", "viewpoint_id"])
    views = store.read_artifact(views_ref, ["views"])["views"] if views_ref is not None else None
    if views is not None:
        _write_view_pngs(run_dir / folder / "views", views_ref, views, m["viewpoint_id"])
    prefix = f"{folder}/" if folder else ""
    cells = []

    def thumbs(stop: int) -> tuple[str | None, str]:  # a stop's view and mask, each a data URI
        view = _thumb(views[stop], jpeg=True) if views is not None else None
        return view, _thumb(m["masks"][stop].astype(np.uint8) * 255, jpeg=False)

    pairs = encoded(thumbs, range(len(m["masks"])))
    for stop, (vid, (view_uri, mask_uri)) in enumerate(zip(m["viewpoint_id"], pairs)):
        view = _img(view_uri, f"view of stop {stop}", lazy=True) if view_uri is not None else ""
        mk = _img(mask_uri, f"mask of stop {stop}", lazy=True)
        cells.append(f'<div class="stop">{view}{mk}<br>stop {stop} · viewpoint {int(vid)}<br>'
                     f'<code>{prefix}masks/{mask_png_name(stop, int(vid))}</code></div>')
    order = "tour order" if not folder else "its program's order"
    return (f"<details><summary>{len(cells)} stops in {order}: what the camera sees (part shaded, the "
            "stop's measured surface tinted green, the mask's outline magenta) and the mask</summary>"
            f"{''.join(cells)}</details>")


def _setup_outputs(refs: Mapping[str, Any], setup: int) -> tuple[Mapping[str, Any] | None, Mapping[str, Any] | None]:
    """The ``setup_masks`` and ``setup_views`` references of further setup ``setup`` (2, 3, ...), or None."""
    def of(name: str) -> Mapping[str, Any] | None:
        items = refs.get(name) or []
        found = [r for r in (items if isinstance(items, list) else [items])
                 if int(store.read_attrs(r)["attrs"].get("setup", 0)) == setup]
        return found[0] if found else None

    return of("setup_masks"), of("setup_views")


def _setups_html(summary: Mapping[str, Any], refs: Mapping[str, Any], run_dir: Path, mesh) -> str:
    robot = summary.get("robot") or {}
    tours = [refs["robot_tour"], *refs.get("setup_tour", [])] if refs.get("robot_tour") is not None else []
    rows = (robot.get("setups") or {}).get("per_setup") or (
        [{"setup": 1, "label": "as placed", "viewpoints": summary.get("selected_count"),
          "cycle_time_s": robot.get("cycle_time_s")}] if tours else [])
    # each figure under its place in summary.json
    keyed = "robot.setups.per_setup.{i}.{k}" if (robot.get("setups") or {}).get("per_setup") else None
    names = {"viewpoints": "selected_count", "cycle_time_s": "robot.cycle_time_s"}

    def key(i: int, k: str) -> str:
        return keyed.format(i=i, k=k) if keyed else names[k]

    out = ["<h2>Setups and stops</h2>"]
    if not rows:
        out.append("<p>A plan without an arm: one setup, the camera stops in tour order "
                   f"(tour length {html.escape(figure_text(summary.get('tour_length_mm')))} mm).</p>")
        return "".join(out) + _stops_html(refs.get("masks"), refs.get("stop_views"), run_dir)
    for i, row in enumerate(rows):
        out.append(f"<h3>Setup {row['setup']}: {html.escape(str(row.get('label', '')))}</h3><table><tr>"
                   f"<th>viewpoints</th>{_figure(key(i, 'viewpoints'), row.get('viewpoints'))}"
                   f"<th>cycle time (s)</th>{_figure(key(i, 'cycle_time_s'), row.get('cycle_time_s'))}"
                   + (f"<th>area added</th>{_figure(key(i, 'area_added_fraction'), row['area_added_fraction'])}"
                      if "area_added_fraction" in row else "") + "</tr></table>")
        T = row.get("T_base_part") or (store.read_attrs(tours[i])["attrs"].get("T_base_part") if i < len(tours) else None)
        if T is not None:
            previous = rows[i - 1].get("T_base_part") if i > 0 else None
            out.append(_resting_html(mesh, np.asarray(T), None if previous is None else np.asarray(previous),
                                     int(row["setup"])))
        if i < len(tours) and "setup_sheet_png" in store.array_names(tours[i]):
            png = store.read_artifact(tours[i], ["setup_sheet_png"])["setup_sheet_png"]
            if png.size:
                out.append(_img(_uri(png.tobytes(), "image/png"), f"setup sheet {row['setup']}", width=1000))
        if i == 0:
            out.append(_stops_html(refs.get("masks"), refs.get("stop_views"), run_dir))
        else:
            out.append(_stops_html(*_setup_outputs(refs, int(row["setup"])), run_dir, setup_dir_name(int(row["setup"]))))
    return "".join(out)


def _region_picture(mesh, scene, faces: np.ndarray, near_mm) -> str:
    """The part from the side of an unmeasured region, the region's faces magenta, a ring at its centre."""
    from PIL import Image, ImageDraw

    colours = np.full((len(mesh.faces), 3), 200, dtype=np.uint8)
    colours[faces] = REGION_RGB
    lo, hi = mesh.bounds
    centre = (lo + hi) / 2.0
    near = np.asarray(near_mm if near_mm is not None else mesh.triangles_center[faces].mean(axis=0), float)
    d = near - centre
    d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-9 else np.array([0.0, 0.0, 1.0])
    rgb = render_part_orthographic(scene, colours, mesh.face_normals, d, lo, hi, size_px=MAP_PX)
    im = Image.fromarray(rgb)
    c, r = project_orthographic(near[None], d, lo, hi, MAP_PX)[0]
    ImageDraw.Draw(im).ellipse([c - 9, r - 9, c + 9, r + 9], outline=(0, 0, 0), width=2)
    return _img(_uri(_png(np.asarray(im)), "image/png"), "where the region is")


def _diagnosis_html(summary: Mapping[str, Any], refs: Mapping[str, Any], mesh, scene) -> str:
    regions = summary.get("uncovered") or []
    out = ["<h2>What is not measured, and why</h2>"]
    if not regions:
        return "".join(out) + "<p>Every face of the part is measured by some candidate.</p>"
    reason = store.read_artifact(refs["diagnosis"], ["reason"])["reason"]
    slugs = {v: int(k) for k, v in store.read_attrs(refs["diagnosis"])["attrs"]["reason_slugs"].items()}
    out.append(f"<p>Unmeasured share of the surface: {_figure('uncovered_area_fraction', summary.get('uncovered_area_fraction'), 'b')}"
               "</p><div class='grid'>")
    for i, r in enumerate(regions):
        faces = np.flatnonzero(reason == slugs.get(r["slug"], -1))
        pic = _region_picture(mesh, scene, faces, r.get("near_mm")) if faces.size else ""
        out.append(f"<figure style='max-width:260px'>{pic}<figcaption><b>{html.escape(r['name'])}</b>: "
                   f"{_figure(f'uncovered.{i}.area_pct', r['area_pct'], 'span')} % of the surface, "
                   f"{r['faces']:,} faces. {html.escape(r['sentence'])}</figcaption></figure>")
    out.append("</div>")
    helps = summary.get("what_would_help") or []
    if helps:
        out.append("<h3>What would help</h3><ul>" + "".join(
            f"<li>{html.escape(h['sentence'])} (<code>{html.escape(str(h['change']))}</code>)</li>" for h in helps) + "</ul>")
    return "".join(out)


def _lineage_html(run_dir: Path) -> str:
    path = run_dir / "lineage.json"
    if not path.is_file():
        return ""
    lin = json.loads(path.read_text())
    rows = "".join(f"<tr><td>{html.escape(a['artifact'])}</td><td>{html.escape(a['task'])}</td>"
                   f"<td><code>{html.escape(a['path'])}</code></td><td><code>{html.escape(a['content_hash'])}</code></td></tr>"
                   for a in lin["artifacts"])
    return (f"<h2>Lineage and audit</h2><p>Code version <code>{html.escape(lin['code_version'])}</code>; every "
            "artifact of the plan with its content hash (SHA-256 of its arrays), as in <code>lineage.json</code>. "
            "To audit the run folder, re-hash every artifact and check that each one's inputs are the artifacts "
            f"listed here: <code>viewplan audit {html.escape(run_dir.name)}</code> (from the folder holding it); "
            f"<code>viewplan replay {html.escape(run_dir.name)}</code> opens its recording.</p>"
            f"<details><summary>{len(lin['artifacts'])} artifacts</summary><table><tr><th>artifact</th><th>task</th>"
            f"<th>path</th><th>content hash</th></tr>{rows}</table></details>")


def _header_html(run: Mapping[str, Any], summary: Mapping[str, Any], config: PlanConfig) -> str:
    name = Path(run["part_path"]).name
    settings = changed_settings(config)
    rows = "".join(f"<tr><td><code>{html.escape(k)}</code></td><td>{html.escape(json.dumps(_portable(v)))}</td>"
                   f"<td>{html.escape(json.dumps(_portable(d)))}</td></tr>" for k, v, d in settings)
    figures = "".join(f"<tr><th>{html.escape(label)}</th>{_figure(key, summary[key])}</tr>"
                      for key, label in FIGURES if key in summary)
    return (f"<h1>Inspection plan: {html.escape(name)}</h1>"
            f"<p>Part file <code>{html.escape(name)}</code>, SHA-256 {_figure('part_sha256', summary['part_sha256'], 'code')}; "
            f"viewplan code version <code>{html.escape(str(summary.get('code_version')))}</code>; written "
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.</p>"
            "<h2>Settings that differ from the defaults</h2>"
            + (f"<table><tr><th>setting</th><th>value</th><th>default</th></tr>{rows}</table>" if settings
               else "<p>None: the plan ran with the default settings.</p>")
            + f"<h2>The plan's figures</h2><table>{figures}</table>")


def _robot_figures(summary: Mapping[str, Any]) -> str:
    robot = summary.get("robot") or {}
    keys = (("model", "arm"), ("reachable_viewpoints", "reachable viewpoints"), ("cycle_time_s", "cycle time (s)"),
            ("unplannable_legs", "legs with no collision-free motion"))
    rows = "".join(f"<tr><th>{label}</th>{_figure('robot.' + k, robot[k])}</tr>" for k, label in keys if k in robot)
    return f"<h3>The cell</h3><table>{rows}</table>" if rows else ""


def _scrub(text: str, roots: Iterable[str]) -> str:
    """The text without any of this machine's folders (longest first)."""
    for root in sorted({r for r in roots if r and len(r) > 1}, key=len, reverse=True):
        text = text.replace(root + "/", "").replace(root, ".")
    return text


def write_report(run: Mapping[str, Any], config: PlanConfig, summary: Mapping[str, Any], refs: Mapping[str, Any]) -> str:
    """Write ``report.html`` into the run folder (see the module docstring); returns its path."""
    run_dir = Path(run["run_dir"])
    mesh, scene = load_mesh(refs["part"]), load_scene(refs["part"])
    body = [
        _header_html(run, summary, config),
        _robot_figures(summary),
        _coverage_map(mesh, scene, _face_state(refs)),
        _curve_section(summary, run_dir),
        _setups_html(summary, refs, run_dir, mesh),
        _diagnosis_html(summary, refs, mesh, scene) if refs.get("diagnosis") is not None else "",
        _lineage_html(run_dir),
    ]
    page = (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>viewplan report: "
            f"{html.escape(Path(run['part_path']).name)}</title><style>{_STYLE}</style></head><body>"
            + "".join(body) + "</body></html>\n")
    roots = [str(run_dir), str(run_dir.parent), str(Path(run["part_path"]).parent), str(Path.home()), str(Path.cwd())]
    path = run_dir / REPORT_NAME
    atomic_write_text(path, _scrub(page, roots))
    return str(path)


def _report_digest(run: Mapping[str, Any], config: PlanConfig, summary: Mapping[str, Any],
                   refs: Mapping[str, Any]) -> str:
    """Digest of everything the report is made from: the run, the settings, the summary, the artifacts
    (their references and the run's lineage) and this module's code.  The run's start time, the
    folders it created and the stages it found cached are left out: the report shows none of them,
    and they differ between a plan and its fully cached rerun."""
    lineage = Path(run["run_dir"]) / "lineage.json"
    run = {k: v for k, v in run.items() if k not in ("started", "created")}
    summary = {k: v for k, v in summary.items() if k != "cached_stages"}
    payload = json.dumps({"run": run, "config": config.model_dump(mode="json"), "summary": summary, "refs": refs,
                          "lineage": lineage.read_text() if lineage.is_file() else None,
                          "code": stage_code_version(__name__)}, sort_keys=True, default=str)
    return store.hash_bytes(payload.encode())


@task(name="write_report", cache_policy=None, persist_result=False)
def write_report_task(run: dict, config: PlanConfig, summary: dict, refs: dict) -> str:
    """`write_report` as the plan's last step, skipped when `REPORT_MANIFEST` says the report was written
    from the same inputs and every file it wrote is there (a fully cached rerun: the same document,
    seconds of rendering saved; its "written" time stays the time it was made)."""
    run_dir = Path(run["run_dir"])
    manifest = run_dir / REPORT_MANIFEST
    digest = _report_digest(run, config, summary, refs)
    try:
        old = json.loads(manifest.read_text(encoding="utf-8"))
        if old.get("digest") == digest and all((run_dir / name).is_file() for name in old["files"]):
            return str(run_dir / REPORT_NAME)
    except (OSError, ValueError, KeyError, TypeError):
        pass
    path = write_report(run, config, summary, refs)
    # the files it writes beside itself: the curve's picture, the stops' views (every setup's)
    extra = [*run_dir.glob("plots/coverage_curve.png"), *run_dir.glob("views/stop*_vp*.png"),
             *run_dir.glob("setup_*/views/stop*_vp*.png")]
    files = [REPORT_NAME, *sorted(str(p.relative_to(run_dir)) for p in extra)]
    atomic_write_text(manifest, json.dumps({"digest": digest, "files": files}, indent=2) + "\n")
    return path


@task(name="publish_report", cache_policy=None, persist_result=False)
def publish_report_task(report_path: str) -> None:
    """A link artifact in the Prefect UI pointing at the run's report."""
    from prefect.artifacts import create_link_artifact

    from tasks.run_artifacts import artifact_keys

    key = artifact_keys(Path(report_path).parent)["summary"].replace("summary-", "report-", 1)
    create_link_artifact(link=Path(report_path).as_uri(), link_text=REPORT_NAME, key=key,
                         description="The plan as one self-contained document (opens from any folder)")


def _resting_html(mesh, T: np.ndarray, previous: np.ndarray | None, setup: int) -> str:
    """What rests on the table in one setup, and where its anchor goes, in words (the sheet shows it)."""
    from viewplan.robot.operator import describe_resting, resting_sentence

    T = np.asarray(T, float)
    resting = describe_resting(mesh.vertices, mesh.faces, T)
    v = np.asarray(mesh.vertices, float) @ T[:3, :3].T + T[:3, 3]
    lo, hi = v.min(axis=0), v.max(axis=0)
    x, y, z = np.round([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], 1) + 0.0  # + 0.0: no "-0.0"
    came = "from its model's orientation" if previous is None else f"as it lay in setup {setup - 1}"
    verb = "Set it down" if previous is None else "Turn it over"
    return (f"<p>{verb} ({came}): {html.escape(resting_sentence(resting).replace('mm^2', 'mm²'))}. Anchor "
            f"(bottom centre of the part's bounding box) at x {x:,.1f}, y {y:,.1f}, z {z:,.1f} mm in the arm's base "
            "frame. The setup sheet below shows both.</p>")


def refs_from_lineage(run_dir: str | Path) -> dict[str, Any]:
    """The plan's artifact references back from its ``lineage.json`` (a name listed twice: a list)."""
    run = Path(run_dir)
    refs: dict[str, Any] = {}
    for a in json.loads((run / "lineage.json").read_text())["artifacts"]:
        ref = {"stage": a["task"], "key": a["key"], "path": str(run / a["path"]), "hash": a["content_hash"]}
        if a["artifact"] in refs:
            prev = refs[a["artifact"]]
            refs[a["artifact"]] = (prev if isinstance(prev, list) else [prev]) + [ref]
        else:
            refs[a["artifact"]] = [ref] if a["artifact"] in ("setup_tour", "setup_toolpath", "setup_masks", "setup_views") else ref
    return refs


def rewrite_report(run_dir: str | Path) -> tuple[str, float]:
    """Write a finished run folder's ``report.html`` again from its files; returns its path and seconds."""
    from viewplan.config import load_config

    run = Path(run_dir).resolve()
    t0 = time.perf_counter()
    part = json.loads((run / "part.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    info = {"run_dir": str(run), "part_path": part["source"], "file_hash": part["sha256"]}
    path = write_report(info, load_config(run / "config.toml"), summary, refs_from_lineage(run))
    return path, time.perf_counter() - t0
