"""A frozen arm model made from a URDF: the chain's analytic kinematics and its links' envelopes.

``arm_from_urdf`` reads the chain (:mod:`viewplan.robot.urdf`), turns it into an analytic
model where its geometry allows (:mod:`viewplan.robot.urdf_kinematics`): a
:class:`~viewplan.robot.models.URModel` for UR geometry, else an
:class:`~viewplan.robot.models.OPWModel` for ortho-parallel geometry with a spherical wrist
(ABB, KUKA, FANUC, Yaskawa and most six-axis industrial arms), each checked against the
chain's FK at 1,000 configurations; and gives each link with collision geometry one to three
capsules fitted to its mesh (:mod:`viewplan.robot.envelopes`), fixed in the model frame that
moves with that link.

Self-collision pairs: the links' own collision meshes are kept with the model, and the link
pairs to check are chosen on them as MoveIt's setup assistant chooses an SRDF's (adjacent,
default, always and never colliding pairs left out, over seeded random configurations:
:mod:`viewplan.robot.self_collision`); every capsule pair of a checked link pair is tested, the
meshes deciding where the capsules overlap; and the camera body against every link up to the
wrist's first axis (the last two links hold the camera).

A chain of six revolute joints with neither geometry (no spherical wrist, skewed axes), or of
seven (a redundant arm such as the Panda), becomes a :class:`~viewplan.robot.models.ChainModel`:
the chain's own FK and the deterministic numerical IK
(:func:`viewplan.robot.numeric_ik.ik_numeric`, the first 8 distinct branches from 32 seeded
starts; a seven-axis arm's third joint held at values ``redundancy_step_deg`` apart, each with
``REDUNDANT_IK_SEEDS`` starts).  A chain of
another length, or with a prismatic joint, is refused here in one line.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import numpy as np

from viewplan.robot.envelopes import Envelope, fit_envelopes
from viewplan.robot.models import Capsule, ChainModel, OPWModel, URModel
from viewplan.robot.self_collision import LinkMeshes, classify_link_pairs, link_meshes_of_chain
from viewplan.robot.urdf import UrdfChain, UrdfError, chain_frames, load_urdf
from viewplan.robot.urdf_kinematics import detect_opw, detect_ur, opw_model_from_chain, ur_model_from_chain

__all__ = ["arm_from_urdf", "link_envelopes", "model_frame_of_links", "ArmFromUrdf", "envelope_report", "URDF_ACCEL_DEG_S2",
           "REDUNDANT_IK_SEEDS"]

#: acceleration limits given to a URDF arm (a URDF has none): deg/s^2 per joint
URDF_ACCEL_DEG_S2 = 240.0
#: a seven-axis arm's numerical IK: seeded starts tried at each held value of its redundant joint
#: (measured on the Panda, 200 poses it reaches: 8 starts find a branch of 97.5 % of them and 6.5 branches
#: a pose, 16 of 99 % and 7.2, in 1.6x the time)
REDUNDANT_IK_SEEDS = 8


class ArmFromUrdf(tuple):
    """``(model, chain, envelopes)``: the model, the chain it came from, the fitted envelopes."""

    @property
    def model(self) -> URModel | OPWModel | ChainModel:
        return self[0]

    @property
    def chain(self) -> UrdfChain:
        return self[1]

    @property
    def envelopes(self) -> tuple[Envelope, ...]:
        return self[2]


def model_frame_of_links(chain: UrdfChain) -> np.ndarray:
    """(k + 1,) int: for each link along the chain, how many movable joints lie before it."""
    moved = np.concatenate([[0], np.cumsum(chain.dof_index >= 0)])
    return moved.astype(np.int64)


def link_envelopes(chain: UrdfChain) -> tuple[Envelope, ...]:
    """The capsules of every link with collision geometry (one to three each, `fit_envelopes`, holding its
    whole surface), in the link's own frame (m), in chain order."""
    return tuple(e for g in chain.geometry for e in fit_envelopes(g.vertices_m, faces=g.faces, link=g.link))


def _capsules_in_model_frames(chain: UrdfChain, model: URModel | OPWModel, envelopes) -> tuple[Capsule, ...]:
    from viewplan.robot import kinematics as kin

    F_chain = chain_frames(chain, np.zeros(chain.dof))  # (k + 1, 4, 4) link frames at zero
    F_model = kin.fk_frames(model, np.zeros(model.dof))  # (d + 1, 4, 4) model frames at zero
    frame_of = model_frame_of_links(chain)
    index = {name: i for i, name in enumerate(chain.link_names)}
    caps = []
    for env in envelopes:
        L = index[env.link]
        m = int(frame_of[L])
        T_model_link = np.linalg.inv(F_model[m]) @ F_chain[L]
        a = T_model_link[:3, :3] @ np.asarray(env.a_m) + T_model_link[:3, 3]
        b = T_model_link[:3, :3] @ np.asarray(env.b_m) + T_model_link[:3, 3]
        caps.append(Capsule(env.link, -1, -1, env.radius_m, frame=m, a_local_m=tuple(map(float, a)), b_local_m=tuple(map(float, b))))
    return tuple(caps)


def _link_meshes(chain: UrdfChain, model) -> LinkMeshes:
    """The chain links' collision meshes in the model frames they move with (unclassified)."""
    from viewplan.robot import kinematics as kin

    F_chain = chain_frames(chain, np.zeros(chain.dof))  # (k + 1, 4, 4) link frames at zero
    F_model = kin.fk_frames(model, np.zeros(model.dof))  # (d + 1, 4, 4) model frames at zero
    frame_of = model_frame_of_links(chain)
    index = {name: i for i, name in enumerate(chain.link_names)}
    T_frame_link = {g.link: np.linalg.inv(F_model[frame_of[index[g.link]]]) @ F_chain[index[g.link]] for g in chain.geometry}
    return link_meshes_of_chain(chain, frame_of, T_frame_link)


def _self_pairs(model, caps: tuple[Capsule, ...], meshes: LinkMeshes) -> tuple[tuple[tuple[int, int], ...], LinkMeshes]:
    """The capsule pairs checked for self-collision, and the meshes with their link pairs classified.

    Link pairs as `viewplan.robot.self_collision.classify_link_pairs` (MoveIt's adjacent, default,
    always and never pairs left out, over seeded samples, the capsules as the broad phase); every
    capsule pair of a checked link pair; and the camera body against every link up to the wrist's
    first axis.
    """
    from viewplan.robot import kinematics as kin
    from viewplan.robot.collision import segment_segment_distance

    link_of = np.array([meshes.names.index(c.name) for c in caps], np.int64)

    def broad(i: int, j: int, F: np.ndarray) -> np.ndarray:
        ci, cj = np.flatnonzero(link_of == i), np.flatnonzero(link_of == j)
        near = np.zeros(F.shape[0], bool)
        for u in ci:
            for v in cj:
                ends = [F[:, caps[k].frame, :3, :3] @ np.asarray(e) + F[:, caps[k].frame, :3, 3]
                        for k in (u, v) for e in (caps[k].a_local_m, caps[k].b_local_m)]
                near |= segment_segment_distance(*ends) < caps[u].radius_m + caps[v].radius_m
        return near

    checked, classes = classify_link_pairs(meshes, lambda q: kin.fk_frames(model, q), model.q_min_rad,
                                           model.q_max_rad, broad=broad)
    links = set(checked)
    pairs = [(i, j) for i in range(len(caps)) for j in range(i + 1, len(caps))
             if (min(link_of[i], link_of[j]), max(link_of[i], link_of[j])) in links]
    tool = len(caps)
    pairs += [(i, tool) for i, c in enumerate(caps) if c.frame <= model.dof - 2]
    return tuple(pairs), dataclasses.replace(meshes, checked=checked, classes=classes,
                                             capsule_link=tuple(int(x) for x in link_of))


@functools.lru_cache(maxsize=8)
def _cached(path: str, mtime_ns: int, base_link: str, tip_link: str, package_paths: tuple[str, ...], name: str,
            redundancy_step_deg: float):
    chain = load_urdf(path, base_link, tip_link, package_paths=package_paths)
    why_ur = detect_ur(chain)
    why_opw = detect_opw(chain) if why_ur else ""
    revolute = all(chain.kinds[e] == "revolute" for e in np.flatnonzero(chain.dof_index >= 0))
    if why_ur and why_opw and not (chain.dof in (6, 7) and revolute):
        what = f"{chain.dof} joints" if revolute else f"{chain.dof} joints, not all revolute"
        raise UrdfError(
            f"{path}: the chain {base_link!r} -> {tip_link!r} has {what}; planning takes six or seven revolute "
            "ones (UR or OPW geometry analytically, any other numerically)"
        )
    if not chain.geometry:
        raise UrdfError(f"{path}: no link of the chain {base_link!r} -> {tip_link!r} has collision geometry")
    envelopes = link_envelopes(chain)
    qdd = tuple(np.radians([URDF_ACCEL_DEG_S2] * chain.dof))
    if why_ur and why_opw:  # neither geometry: the chain itself, with the numerical IK
        bare = ChainModel(name=name, chain=chain, q_min_rad=tuple(chain.q_min), q_max_rad=tuple(chain.q_max),
                          qd_max_rad_s=tuple(chain.qd_max), qdd_max_rad_s2=qdd, link_capsules=(),
                          self_collision_pairs=(), joint_names=tuple(chain.joint_names),
                          source=f"{chain.path} sha256:{chain.sha256[:16]}", redundancy_step_deg=float(redundancy_step_deg),
                          ik_seeds=32 if chain.dof == 6 else REDUNDANT_IK_SEEDS)
    else:
        extract = opw_model_from_chain if why_ur else ur_model_from_chain
        bare = extract(chain, name=name, qdd_max_rad_s2=qdd)
    caps = _capsules_in_model_frames(chain, bare, envelopes)
    pairs, meshes = _self_pairs(bare, caps, _link_meshes(chain, bare))
    model = dataclasses.replace(bare, link_capsules=caps, self_collision_pairs=pairs, link_meshes=meshes)
    return ArmFromUrdf((model, chain, envelopes))


def arm_from_urdf(path: str | Path, base_link: str, tip_link: str, *, package_paths=(), name: str | None = None,
                  redundancy_step_deg: float = 30.0) -> ArmFromUrdf:
    """The planning model of the arm a URDF describes (cached per file version).

    Parameters
    ----------
    path : .urdf or .xacro
    base_link, tip_link : the chain's ends (the tip is the tool flange the camera is mounted on)
    package_paths : folders for ``package://`` mesh paths
    name : the model's name (default: ``urdf:<robot name>``)
    redundancy_step_deg : a seven-axis arm's numerical IK holds its third joint at values this far apart, deg

    Raises
    ------
    UrdfError : one line (see :func:`viewplan.robot.urdf.load_urdf` and
        :func:`viewplan.robot.urdf_kinematics.ur_model_from_chain`)
    """
    p = Path(path)
    if not p.is_file():
        raise UrdfError(f"{p}: no such URDF file")
    pkg = tuple(str(x) for x in package_paths)
    return _cached(str(p.resolve()), p.stat().st_mtime_ns, base_link, tip_link, pkg, name or f"urdf:{p.stem}",
                   float(redundancy_step_deg))


def envelope_report(arm: ArmFromUrdf) -> list[dict]:
    """Per link: its envelope's radius (mm), length (mm) and inflation (volume over hull volume)."""
    return [
        {"link": e.link, "radius_mm": e.radius_m * 1000.0,
         "length_mm": math.dist(e.a_m, e.b_m) * 1000.0, "inflation": e.inflation}
        for e in arm.envelopes
    ]
