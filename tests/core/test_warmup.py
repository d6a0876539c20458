"""`viewplan.warmup`: the kernels a default plan compiles, named so that they can be compiled ahead.

Compiling them all takes 20 s or more with an empty cache, so these tests check
the list without compiling: every entry is a cached numba kernel, its argument
types parse and have the kernel's arity, and the stages' own calls use those
types (a kernel called by a tiny case compiles no other signature than the
listed one: checked for the cheap kernels of the sampling stage).
"""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import trimesh

from viewplan.warmup import DEFAULT_PLAN_KERNELS, WarmReport, kernel_signature, load_kernels, warm_kernels


def test_every_listed_kernel_is_a_cached_numba_kernel_of_that_arity():
    pairs = load_kernels()
    assert len(pairs) == len(DEFAULT_PLAN_KERNELS)
    for (module, name, _), (dispatcher, signature) in zip(DEFAULT_PLAN_KERNELS, pairs):
        assert hasattr(dispatcher, "compile") and dispatcher.py_func.__name__ == name, (module, name)
        assert dispatcher.stats.cache_path is not None, f"{module}.{name} has no cache=True"
        assert len(signature) == len(inspect.signature(dispatcher.py_func).parameters), (module, name)


def test_signatures_are_what_a_call_gives():
    import numba

    sig = kernel_signature("float64[:, ::1], int64, boolean[::1]")
    assert sig == (numba.typeof(np.zeros((2, 3))), numba.int64, numba.typeof(np.zeros(2, dtype=bool)))


def test_the_candidate_points_stage_calls_its_kernels_with_the_listed_types():
    from viewplan.coverage import candidate_points, lattice

    modules = {"_band": lattice, "_project": lattice, "_cell_keys": candidate_points, "_max_turn": candidate_points,
               "_poisson_thin": candidate_points}
    names = tuple(modules)
    listed = {name: kernel_signature(types) for _, name, types in DEFAULT_PLAN_KERNELS if name in names}
    report = warm_kernels([(getattr(modules[n], n), listed[n]) for n in names])
    assert isinstance(report, WarmReport) and report.loaded + report.compiled == len(names)
    before = {n: set(getattr(modules[n], n).signatures) for n in names}
    mesh = trimesh.creation.box((20.0, 14.0, 8.0))
    spacing = candidate_points.SurfaceSpacing(flat_mm=6.0, curved_mm=3.0, turn_full_deg=30.0)
    _, faces, _ = candidate_points.sample_candidate_points(mesh, spacing, seed=0)
    candidate_points.thin_faces(mesh, faces, 4.0, seed=0)  # the visibility stage's call of _poisson_thin
    for n in names:
        assert set(getattr(modules[n], n).signatures) - before[n] == set(), f"{n} compiled a signature not listed"
        assert listed[n] in before[n]


def test_the_arm_calls_its_kernels_with_the_listed_types():
    """A plan with an arm warms `ROBOT_KERNELS`; the reach stage's FK and the joint-space tour call them so."""
    from viewplan.robot import kinematics, ordering
    from viewplan.robot.models import UR5E
    from viewplan.warmup import ROBOT_KERNELS

    pairs = load_kernels(DEFAULT_PLAN_KERNELS[:1] + ROBOT_KERNELS)[1:]
    assert [d.py_func.__name__ for d, _ in pairs] == [name for _, name, _ in ROBOT_KERNELS]
    warm_kernels(pairs)
    before = {d.py_func.__name__: set(d.signatures) for d, _ in pairs}
    kinematics.fk(UR5E, np.zeros((3, 6)))
    configs = np.zeros((4, 2, 6))
    ordering.stop_cost_matrix(configs, np.ones((4, 2), bool), UR5E.qd_max_rad_s, UR5E.qdd_max_rad_s2)
    for dispatcher, signature in pairs:
        name = dispatcher.py_func.__name__
        assert set(dispatcher.signatures) - before[name] == set(), f"{name} compiled a signature not listed"
        assert signature in before[name]


def test_a_plan_with_an_arm_warms_its_kernels_where_their_stages_run():
    from viewplan.warmup import ROBOT_KERNELS, plan_kernels

    assert plan_kernels() == DEFAULT_PLAN_KERNELS
    names = [name for _, name, _ in plan_kernels(robot=True)]
    assert sorted(names) == sorted([n for _, n, _ in DEFAULT_PLAN_KERNELS + ROBOT_KERNELS])
    # reach runs after the visibility chunks and before their merge; the joint-space tour after the tour
    assert names.index("_candidates") < names.index("_dh_chain") < names.index("_accumulate")
    assert names.index("_deposit") < names.index("_min_pair_times")


def test_an_arm_from_its_urdf_calls_its_kernels_with_the_listed_types():
    """A URDF arm warms its mesh self-collision; a chain model (the Panda) its numerical IK too, each
    where the reach stage runs; a call of each compiles no signature other than the listed one."""
    import pytest

    from viewplan.warmup import NUMERIC_IK_KERNELS, URDF_KERNELS, plan_kernels

    panda = Path(__file__).resolve().parents[2].parent / "shared" / "robots" / "panda_description" / "urdf" / "panda.urdf"
    names = [name for _, name, _ in plan_kernels(robot=True, urdf=True, numeric_ik=True)]
    i = names.index("_candidates")
    assert names[i + 1 : i + 4] == ["_dh_chain", "_ik_kernel", "_posed_near_edges"]
    assert "_ik_kernel" not in [n for _, n, _ in plan_kernels(robot=True, urdf=True)]
    assert plan_kernels(robot=True) == plan_kernels(robot=True, urdf=False)
    if not panda.is_file():
        pytest.skip("../shared/robots is not here")
    from viewplan.robot import kinematics
    from viewplan.robot.collision import state_reasons
    from viewplan.robot.config import RobotConfig, build_cell

    pairs = load_kernels(DEFAULT_PLAN_KERNELS[:1] + URDF_KERNELS + NUMERIC_IK_KERNELS)[1:]
    warm_kernels(pairs)
    before = {d.py_func.__name__: set(d.signatures) for d, _ in pairs}
    box = trimesh.creation.box(extents=(120, 80, 60))
    cell = build_cell(RobotConfig(urdf=str(panda), tip_link="panda_hand"), box.vertices, box.faces)
    model = cell.model
    rng = np.random.default_rng(0)
    q = np.asarray(model.q_min_rad) + (np.asarray(model.q_max_rad) - np.asarray(model.q_min_rad)) * rng.random((200, 7))
    state_reasons(cell, q)
    kinematics.ik(model, kinematics.fk(model, q[:2]))
    for dispatcher, signature in pairs:
        name = dispatcher.py_func.__name__
        assert set(dispatcher.signatures) - before[name] == set(), f"{name} compiled a signature not listed"
        assert signature in before[name]


def test_a_small_plan_leaves_the_set_cover_search_to_its_stages():
    from viewplan.warmup import COVER_SEARCH_KERNELS, plan_kernels

    assert [n for _, n, _ in COVER_SEARCH_KERNELS] == ["_climb", "_dual_value", "_neighbour_lists", "_rwls"]
    small = plan_kernels(cover_search=False)
    assert small == tuple(k for k in DEFAULT_PLAN_KERNELS if k not in COVER_SEARCH_KERNELS)
    assert [k for k in plan_kernels(robot=True, cover_search=False) if k in COVER_SEARCH_KERNELS] == []
