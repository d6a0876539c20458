"""Selection tasks on a tiny run folder: artifacts written, results recounted from the matrix, choice, compare.json."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh

from tasks import store
from tasks.compare import COMPARE_FILE, build_compare, format_compare_table, write_compare_task
from tasks.plots import plot_selection_task
from tasks.selection import choose_selection_task, pick_method
from tasks.selection_greedy import select_greedy_task
from tasks.selection_exact import lower_bound_task, reduce_cover_task, select_exact_task
from tasks.selection_weighted import select_weighted_task
from tasks.selection_annealing import select_annealing_task
from viewplan.coverage.reduction import quantize_area, reduce_matrix

WEIGHTED = {"evaluations": 6, "workers": 2}
ANNEALING = {"temperature0": 1.0, "swaps0": 2.0, "decay": 1e-3, "iterations": 3000, "n0_step": 1, "max_trials": 4,
      "trace_points": 100}
EXACT = {"node_limit": 500, "lp_iteration_limit": 20_000, "ipm_iteration_limit": 400, "lagrangian_evaluations": 400,
         "time_limit_s": None, "mip_rel_gap": 0.0}
MEMORY_GB = 6.0


def _write(run_dir: Path, stage: str, arrays: dict, *, attrs: dict | None = None, params: dict | None = None) -> dict:
    key = store.stage_key(stage, params or {}, {})
    return store.write_artifact(run_dir, stage, key, arrays, params=params or {}, inputs={}, attrs=attrs)


def build_run(run_dir: Path, *, viewpoints: int = 40, seed: int = 3) -> dict:
    """An icosphere ``part`` and a ``visibility`` artifact (faces within 50 degrees of a viewpoint's axis)."""
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    # not perfectly symmetric: equal face areas everywhere make the annealing's choices ties
    mesh = trimesh.Trimesh(mesh.vertices + np.random.default_rng(7).normal(0.0, 0.1, mesh.vertices.shape), mesh.faces)
    f = len(mesh.faces)
    normal = np.asarray(mesh.face_normals)
    part = _write(run_dir, "part", {
        "vertices": np.asarray(mesh.vertices, dtype=np.float64), "faces": np.asarray(mesh.faces, dtype=np.int64),
        "face_area": np.asarray(mesh.area_faces), "face_normal": normal,
        "face_centroid": np.asarray(mesh.triangles_center),
    }, attrs={"faces": f})
    seed_face = np.sort(rng.choice(f, viewpoints, replace=False))
    cosines = normal @ normal[seed_face].T  # (f, p)
    hidden = rng.random(f) < 0.04  # a few faces no viewpoint measures
    cols = [np.flatnonzero((cosines[:, j] > np.cos(np.radians(50))) & ~hidden).astype(np.int32) for j in range(viewpoints)]
    indptr = np.concatenate([[0], np.cumsum([c.size for c in cols])]).astype(np.int64)
    indices = np.concatenate(cols)
    seen = np.zeros(f, dtype=bool)
    seen[indices] = True
    area = quantize_area(np.asarray(mesh.area_faces))
    m = sp.csc_array((np.ones(indices.size, dtype=bool), indices, indptr), shape=(f, viewpoints))
    red = reduce_matrix(m, area)
    vis = _write(run_dir, "visibility", {
        "element_indptr": red.matrix.indptr.astype(np.int64), "element_indices": red.matrix.indices.astype(np.int32),
        "unit_element": red.face_element, "element_area": red.element_area, "element_unit": red.representative,
        "viewpoint_candidate": seed_face.astype(np.int64), "measurable_unit": seen, "measurable_face": seen,
        "unit_face": np.arange(f, dtype=np.int64), "face_unit": np.arange(f, dtype=np.int64),
    }, attrs={"faces": f, "viewpoints": viewpoints, "measurable_area_mm2": float(area[seen].sum()),
              "area_mm2": float(area.sum()), "nnz": int(m.nnz), "elements": int(red.matrix.shape[0])})
    return {"part": part, "visibility": vis, "matrix": m, "area": area, "seen": seen}


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    run_dir = tmp_path_factory.mktemp("run")
    r = build_run(run_dir)
    r["run_dir"] = str(run_dir)
    part, vis = r["part"], r["visibility"]
    r["select_greedy"] = select_greedy_task.fn(str(run_dir), part, vis)
    r["select_weighted"] = select_weighted_task.fn(str(run_dir), part, vis, WEIGHTED, 0)
    r["select_annealing"] = select_annealing_task.fn(str(run_dir), part, vis, r["select_greedy"], ANNEALING, 0)
    r["cover_reduction"] = reduce_cover_task.fn(str(run_dir), vis, MEMORY_GB)
    r["lower_bound"] = lower_bound_task.fn(str(run_dir), vis, r["cover_reduction"], EXACT, MEMORY_GB)
    r["select_exact"] = select_exact_task.fn(
        str(run_dir), part, vis, r["cover_reduction"], [r["select_greedy"], r["select_annealing"], r["select_weighted"]], EXACT, r["lower_bound"], MEMORY_GB, 0
    )
    return r


METHODS = ("greedy", "weighted", "annealing", "exact")


def _missing(r: dict, selected: np.ndarray) -> float:
    covered = np.asarray(r["matrix"][:, selected].sum(axis=1)).ravel() > 0
    return float(r["area"][r["seen"] & ~covered].sum())


@pytest.mark.parametrize("method", METHODS)
def test_each_method_writes_its_artifact_and_covers_what_it_claims(run, method):
    ref = run[f"select_{method}"]
    assert ref["stage"] == f"select_{method}"
    assert store.verify_artifact(ref, deep=True)
    a = store.read_artifact(ref)
    attrs = store.read_attrs(ref)["attrs"]
    for key in ("count", "valid", "lower_bound", "gap", "seconds", "time_limited"):
        assert key in attrs, key
    sel = a["selected_index"]
    assert sel.dtype == np.int64 and sel.size == attrs["count"] == len(set(sel.tolist()))
    assert sel.min() >= 0 and sel.max() < run["matrix"].shape[1]
    # recounted from the matrix, not from the method's bookkeeping
    recount = np.asarray(run["matrix"][:, sel].sum(axis=1)).ravel()
    np.testing.assert_array_equal(a["coverage_count"], recount)
    missing = _missing(run, sel)
    assert attrs["missing_area_mm2"] == pytest.approx(missing, abs=1e-9)
    # one meaning of valid: a full cover of the measurable area
    assert attrs["valid"] == (missing == 0.0)
    if method == "annealing":
        greedy = store.read_artifact(run["select_greedy"], ["trace_area_added"])["trace_area_added"]
        assert attrs["within_tolerance"] == (missing <= greedy[-1] * (1 + 1e-9))  # the study's relaxed rule, reported
        assert attrs["count"] <= store.read_attrs(run["select_greedy"])["attrs"]["count"]
    else:
        assert attrs["valid"] and missing == 0.0
    # every method has the step traces, in its selection order
    assert a["trace_area_added"].size == sel.size
    np.testing.assert_allclose(np.cumsum(a["trace_area_added"])[-1], run["area"][recount > 0].sum())


def test_method_traces(run):
    weighted = store.read_artifact(run["select_weighted"])
    assert weighted["trace_cost"].size == WEIGHTED["evaluations"]
    assert weighted["trace_best_cost"][-1] == store.read_attrs(run["select_weighted"])["attrs"]["count"]
    assert weighted["trace_cost"][0] == store.read_attrs(run["select_greedy"])["attrs"]["count"]  # the greedy's weights (1, 0, ..., 0) first
    annealing = store.read_artifact(run["select_annealing"])
    for key in ("trace_cost", "trace_best_cost", "trace_temperature", "trace_n_swap", "trace_trial_n0"):
        assert key in annealing, key


def test_bound_below_every_full_cover_and_exact_proves_it(run):
    bound = int(store.read_artifact(run["lower_bound"])["lower_bound"][0])
    counts = {m: store.read_attrs(run[f"select_{m}"])["attrs"]["count"] for m in METHODS}
    for m in ("greedy", "weighted", "exact"):
        assert bound <= counts[m], m
    exact = store.read_attrs(run["select_exact"])["attrs"]
    assert exact["lower_bound"] >= bound
    assert exact["count"] == exact["lower_bound"] and exact["gap"] == 0.0  # tiny instance: proven optimal
    assert exact["count"] <= min(counts["greedy"], counts["weighted"])


def test_same_seed_same_result(run, tmp_path):
    again = build_run(tmp_path)
    greedy = select_greedy_task.fn(str(tmp_path), again["part"], again["visibility"])
    for task, args, name in ((select_weighted_task, (WEIGHTED, 0), "select_weighted"), (select_annealing_task, (ANNEALING, 0), "select_annealing")):
        extra = (greedy,) if name == "select_annealing" else ()
        ref = task.fn(str(tmp_path), again["part"], again["visibility"], *extra, *args)
        np.testing.assert_array_equal(store.read_artifact(ref, ["selected_index"])["selected_index"],
                                      store.read_artifact(run[name], ["selected_index"])["selected_index"])


def _choose(run, refs, method, bound=None):
    return choose_selection_task.fn(run["run_dir"], run["visibility"], refs, method, bound, EXACT, 0)


def test_choose_picks_the_smallest_full_cover(run):
    refs = [run[f"select_{m}"] for m in METHODS]
    ref = _choose(run, refs, "best", run["lower_bound"])
    attrs = store.read_attrs(ref)["attrs"]
    assert ref["stage"] == "selection" and attrs["valid"] and attrs["missing_area_mm2"] == 0.0
    assert attrs["count"] == min(attrs["counts"].values())
    chosen = store.read_artifact(ref)["selected_index"]
    assert _missing(run, chosen) == 0.0
    assert attrs["lower_bound"] == int(store.read_artifact(run["lower_bound"])["lower_bound"][0])
    named = _choose(run, refs, "weighted")
    assert store.read_attrs(named)["attrs"]["method"] == "weighted"
    with pytest.raises(ValueError, match="only"):
        _choose(run, refs[:2], "exact")


def test_a_selection_leaving_area_unseen_is_completed_before_the_tour(run, tmp_path):
    """The annealing under the study's relaxed rule may leave area unseen: the tour still gets a full cover."""
    full = store.read_artifact(run["select_exact"], ["selected_index"])["selected_index"]
    short = full[:-2]
    m = run["matrix"]
    fake = _write(Path(run["run_dir"]), "select_annealing", {"selected_index": short.astype(np.int64)},
                  attrs={"count": int(short.size), "valid": False, "within_tolerance": True,
                         "missing_area_mm2": _missing(run, short)}, params={"fake": 1})
    assert _missing(run, short) > 0
    ref = _choose(run, [fake], "best")
    attrs = store.read_attrs(ref)["attrs"]
    sel = store.read_artifact(ref)["selected_index"]
    assert attrs["valid"] and attrs["missing_area_mm2"] == 0.0 and attrs["completed_with"] >= 1
    assert np.all(np.asarray(m[:, sel].sum(axis=1)).ravel()[run["seen"]] > 0)  # every measurable face covered
    assert attrs["method_missing_area_mm2"] > 0


def test_lower_bound_artifact_says_how_its_rows_were_generated(run):
    """Row generation forced on (every instance is above 0 nonzeros): the artifact records the LP solves,
    the rows and that it converged, with the full LP's bound."""
    lp = {**EXACT, "bound": "lp"}
    forced = lower_bound_task.fn(run["run_dir"], run["visibility"], run["cover_reduction"],
                                 {**lp, "lp_row_generation_nnz": 0, "lp_rows_start": 0.05}, MEMORY_GB)
    whole = lower_bound_task.fn(run["run_dir"], run["visibility"], run["cover_reduction"], lp, MEMORY_GB)
    attrs, full = store.read_attrs(forced)["attrs"], store.read_attrs(whole)["attrs"]
    assert "row generation" in attrs["lp_status"] and attrs["lp_converged"] and attrs["lp_rounds"] >= 2
    assert attrs["lp_rows"] == attrs["lp_round_rows"][-1] <= attrs["lp_rows_total"] == full["lp_rows_total"]
    assert full["lp_rounds"] == 1 and full["lp_converged"] and full["method"] == "lp"
    assert int(store.read_artifact(forced)["lower_bound"][0]) == int(store.read_artifact(whole)["lower_bound"][0])


def test_the_default_bound_is_the_lagrangian_one_and_at_most_the_lp(run):
    default = store.read_attrs(run["lower_bound"])["attrs"]
    lp = lower_bound_task.fn(run["run_dir"], run["visibility"], run["cover_reduction"], {**EXACT, "bound": "lp"},
                             MEMORY_GB)
    assert default["method"] == "lagrangian" and default["lagrangian_evaluations"] <= 400
    assert 0 <= int(store.read_artifact(run["lower_bound"])["lower_bound"][0]) <= int(store.read_artifact(lp)["lower_bound"][0])


def test_exact_cover_steps_aside_when_its_model_exceeds_the_memory_budget(run):
    tiny = 1e-6  # GiB: less than any model
    reduction = reduce_cover_task.fn(run["run_dir"], run["visibility"], tiny)
    assert store.read_attrs(reduction)["attrs"]["skipped"].startswith("the cover model")
    bound = lower_bound_task.fn(run["run_dir"], run["visibility"], reduction, EXACT, tiny)
    assert store.read_attrs(bound)["attrs"]["skipped"].startswith("the cover model")
    exact = select_exact_task.fn(run["run_dir"], run["part"], run["visibility"], reduction, [run["select_greedy"]], EXACT,
                                 bound, tiny, 0)
    attrs = store.read_attrs(exact)["attrs"]
    assert attrs["skipped"] and "execution.memory_gb" in attrs["skipped"] and not attrs["valid"]
    # the plan goes on with the other methods
    ref = _choose(run, [run["select_greedy"], exact], "best", bound)
    assert store.read_attrs(ref)["attrs"]["method"] == "greedy" and store.read_attrs(ref)["attrs"]["lower_bound"] is None


def test_pick_method_order_and_validity():
    a = {"weighted": {"count": 5, "valid": True}, "exact": {"count": 5, "valid": True},
         "annealing": {"count": 4, "valid": False}, "greedy": {"count": 6, "valid": True}}
    assert pick_method(a, "best") == "exact"  # tie: exact before weighted; annealing is smaller but invalid
    a["annealing"]["valid"] = True
    assert pick_method(a, "best") == "annealing"
    a["greedy"]["count"] = 4
    assert pick_method(a, "best") == "greedy"  # tie: greedy first
    assert pick_method({"weighted": {"count": 9, "valid": False}}, "best") == "weighted"  # nothing valid: smallest anyway
    with pytest.raises(ValueError):
        pick_method({}, "best")


def test_compare_json_has_the_keys(run):
    refs = [run[f"select_{m}"] for m in METHODS]
    choice = _choose(run, refs, "best", run["lower_bound"])
    compare = write_compare_task.fn(run["run_dir"], run["visibility"], refs, run["lower_bound"], choice, "x.stl")
    on_disk = json.loads((Path(run["run_dir"]) / COMPARE_FILE).read_text())
    assert on_disk == json.loads(json.dumps(compare))
    assert set(compare["methods"]) == set(METHODS)
    greedy_count = compare["methods"]["greedy"]["count"]
    for m, r in compare["methods"].items():
        for key in ("count", "lower_bound", "gap", "seconds", "valid", "reduction_vs_candidates", "vs_greedy"):
            assert key in r, (m, key)
        assert r["lower_bound"] == compare["lower_bound"]
        assert r["reduction_vs_candidates"] == pytest.approx(1 - r["count"] / compare["candidates"])
        assert r["vs_greedy"] == pytest.approx(r["count"] / greedy_count - 1)
    assert compare["chosen"] == store.read_attrs(choice)["attrs"]["method"]
    table = format_compare_table(compare)
    for text in ("Method 1", "Method 2", "Method 3", "Exact", "402", "428", "382", "3.5 days", "9 h", "4,552"):
        assert text in table, text
    assert build_compare(run["run_dir"], run["visibility"], refs, None)["lower_bound"] is not None  # exact's own bound


def test_plots_are_written_once_and_redrawn_when_deleted(run):
    refs = [run[f"select_{m}"] for m in METHODS]
    plots = plot_selection_task.fn(run["run_dir"], run["part"], run["visibility"], refs)
    expected = {"area_added", "times_seen", "weighted_cost", "annealing_cost", *(f"coverage_{m}" for m in METHODS)}
    assert set(plots) == expected
    for path in plots.values():
        assert Path(path).is_file() and Path(path).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stamp = {k: os.stat(p).st_mtime_ns for k, p in plots.items()}
    time.sleep(0.01)
    assert plot_selection_task.fn(run["run_dir"], run["part"], run["visibility"], refs) == plots
    assert {k: os.stat(p).st_mtime_ns for k, p in plots.items()} == stamp  # same inputs: nothing redrawn
    Path(plots["annealing_cost"]).unlink()
    plot_selection_task.fn(run["run_dir"], run["part"], run["visibility"], refs)
    assert Path(plots["annealing_cost"]).is_file()


def test_coverage_splat_keeps_the_nearest_face():
    from tasks.plots import _splat

    u = np.array([0.0, 0.0, 5.0])
    v = np.array([0.0, 0.0, 5.0])
    depth = np.array([2.0, 1.0, 3.0])  # the second point is nearer than the first, same place
    rgba = np.array([[1.0, 0, 0, 1], [0, 1.0, 0, 1], [0, 0, 1.0, 1]])
    image = _splat(u, v, depth, rgba, 0.5, 20)
    drawn = image[image[..., 3] > 0][:, :3]
    assert not np.any(np.all(drawn == [1.0, 0, 0], axis=1))  # the far red point is hidden everywhere
    assert np.any(np.all(drawn == [0, 1.0, 0], axis=1)) and np.any(np.all(drawn == [0, 0, 1.0], axis=1))
