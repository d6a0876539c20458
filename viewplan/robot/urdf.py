"""An arm's kinematic chain and collision meshes read from its URDF (or xacro), without ROS.

The reader keeps what planning needs and ignores the rest, as ROS tools do: links, joints
(origin, axis, type, limits, mimic), and each link's ``<collision>`` geometry (meshes, boxes,
cylinders, spheres); ``<transmission>``, ``<gazebo>``, ``<visual>``, ``<inertial>`` and unknown
tags are skipped.  A ``.xacro`` file is compiled first by ``xacrodoc`` (no ROS install).

``package://PKG/rest`` mesh paths are resolved, in order, against every folder of the search
path (``PATH/PKG/rest`` and ``PATH/rest``), then against the URDF's own folder and each of its
parents (the same two forms), the way a ROS workspace's share folders are searched.

Why not yourdfpy: it pulls ``trimesh[easy]`` (embreex among it), which would switch
trimesh's ray backend for the rest of viewplan, and it computes forward kinematics per
configuration in Python; the chain here is a few arrays, and :func:`chain_frames` is
vectorised over configurations.

Conventions: lengths in metres as in the URDF (``_m``), angles in radians; the chain's frames
are given in the base link's frame.  Every refusal is a :class:`UrdfError`, one line naming
the file and what is wrong.
"""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "UrdfError",
    "LinkGeometry",
    "UrdfChain",
    "load_urdf",
    "chain_frames",
    "chain_fk",
    "chain_jacobian",
    "joint_axes_at",
    "resolve_mesh_path",
    "root_link",
]

#: joint types a chain may hold (continuous = revolute without limits)
_MOVABLE = ("revolute", "continuous", "prismatic")


class UrdfError(ValueError):
    """A URDF that cannot describe the arm: one line naming the file and the problem."""


@dataclass(frozen=True)
class LinkGeometry:
    """The collision geometry of one link, in that link's frame.

    Attributes
    ----------
    link : str
    vertices_m : (v, 3) float, m (every collision element of the link, placed and scaled)
    faces : (f, 3) int
    sources : tuple of str, the mesh files (or primitive names) it was made of
    """

    link: str
    vertices_m: np.ndarray
    faces: np.ndarray
    sources: tuple[str, ...]


@dataclass(frozen=True)
class UrdfChain:
    """The serial chain from ``base_link`` to ``tip_link`` (immutable model).

    Attributes
    ----------
    name : str, the robot's name in the file
    path : str, the file read
    sha256 : str, hash of the (compiled) URDF text
    base_link, tip_link : str
    element_names : tuple of str, the k joints along the chain, fixed ones included
    element_child : tuple of str, the link each element leads to
    origins : (k, 4, 4) float, each joint's origin in its parent link's frame, m
    axes : (k, 3) float, unit axis in the joint frame (zero for fixed joints)
    kinds : tuple of str, 'revolute', 'prismatic' or 'fixed' ('continuous' read as revolute)
    dof_index : (k,) int, the joint's index among the n movable ones, -1 if fixed
    joint_names : tuple of str, the n movable joints in chain order
    q_min, q_max : (n,) float, rad or m ('continuous': -2 pi .. 2 pi)
    qd_max : (n,) float, rad/s or m/s (the URDF's ``velocity``)
    geometry : tuple of LinkGeometry, the chain's links that have collision geometry
    """

    name: str
    path: str
    sha256: str
    base_link: str
    tip_link: str
    element_names: tuple[str, ...]
    element_child: tuple[str, ...]
    origins: np.ndarray
    axes: np.ndarray
    kinds: tuple[str, ...]
    dof_index: np.ndarray
    joint_names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    geometry: tuple[LinkGeometry, ...] = field(default=(), repr=False)

    @property
    def dof(self) -> int:
        """Number of movable joints n."""
        return len(self.joint_names)

    @property
    def link_names(self) -> tuple[str, ...]:
        """(k + 1) links along the chain: the base, then each element's child."""
        return (self.base_link,) + self.element_child


# ----------------------------------------------------------------------------- parsing


def _floats(text: str | None, count: int, what: str, where: str) -> np.ndarray:
    if text is None:
        return np.zeros(count)
    parts = text.split()
    if len(parts) != count:
        raise UrdfError(f"{where}: {what} needs {count} numbers, got {text!r}")
    try:
        vals = np.array([float(p) for p in parts])
    except ValueError:
        raise UrdfError(f"{where}: {what} is not numeric: {text!r}") from None
    if not np.all(np.isfinite(vals)):
        raise UrdfError(f"{where}: {what} holds a non-finite value: {text!r}")
    return vals


def _float_attr(el: ET.Element, name: str, default: float | None, where: str) -> float | None:
    text = el.get(name)
    if text is None:
        return default
    return float(_floats(text, 1, name, where)[0])


def _pose(el: ET.Element | None, where: str) -> np.ndarray:
    """(4, 4) from an ``<origin xyz rpy>`` element (URDF: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    T = np.eye(4)
    if el is None:
        return T
    x = _floats(el.get("xyz"), 3, "origin xyz", where)
    r, p, y = _floats(el.get("rpy"), 3, "origin rpy", where)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = x
    return T


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise UrdfError(f"{path}: no such URDF file")
    if path.suffix == ".xacro" or path.name.endswith(".urdf.xacro"):
        try:
            from xacrodoc import XacroDoc
        except ImportError:  # pragma: no cover - a declared dependency
            raise UrdfError(f"{path}: a .xacro file needs the xacrodoc package") from None
        try:
            return XacroDoc.from_file(str(path)).to_urdf_string()
        except Exception as exc:  # xacro raises many kinds
            raise UrdfError(f"{path}: xacro could not compile it: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UrdfError(f"{path}: cannot read it: {exc}") from None


def resolve_mesh_path(uri: str, urdf_path: Path, package_paths: tuple[Path, ...] = ()) -> Path | None:
    """The file a URDF mesh ``filename`` names, or None where no candidate exists.

    ``package://PKG/rest``: ``P/PKG/rest`` or ``P/rest`` for P in ``package_paths``, then the
    URDF's folder and each parent; ``file://`` absolute; anything else relative to the URDF.
    """
    if uri.startswith("file://"):
        p = Path(uri[len("file://") :])
        return p if p.is_file() else None
    if not uri.startswith("package://"):
        p = Path(uri) if Path(uri).is_absolute() else urdf_path.parent / uri
        return p if p.is_file() else None
    pkg, _, rest = uri[len("package://") :].partition("/")
    roots = [Path(p) for p in package_paths] + [urdf_path.parent, *urdf_path.parent.parents]
    for root in roots:
        for cand in (root / pkg / rest, root / rest):
            if cand.is_file():
                return cand
    return None


def _primitive(geom: ET.Element, where: str):
    import trimesh

    if (box := geom.find("box")) is not None:
        return trimesh.creation.box(extents=_floats(box.get("size"), 3, "box size", where)), "box"
    if (cyl := geom.find("cylinder")) is not None:
        r = _float_attr(cyl, "radius", None, where)
        h = _float_attr(cyl, "length", None, where)
        if r is None or h is None:
            raise UrdfError(f"{where}: cylinder needs radius and length")
        return trimesh.creation.cylinder(radius=r, height=h, sections=32), "cylinder"
    if (sph := geom.find("sphere")) is not None:
        r = _float_attr(sph, "radius", None, where)
        if r is None:
            raise UrdfError(f"{where}: sphere needs a radius")
        return trimesh.creation.icosphere(subdivisions=2, radius=r), "sphere"
    return None, None


def _load_mesh_file(path: Path, where: str):
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:
        raise UrdfError(f"{where}: cannot read mesh {path}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise UrdfError(f"{where}: mesh {path} holds no triangles")
    if not np.all(np.isfinite(mesh.vertices)):
        raise UrdfError(f"{where}: mesh {path} has non-finite vertex coordinates")
    return mesh


def _link_geometry(link: ET.Element, urdf_path: Path, package_paths: tuple[Path, ...]) -> LinkGeometry | None:
    """Every ``<collision>`` element of a link, merged into one mesh in the link frame (m)."""
    name = link.get("name", "")
    verts, faces, sources, offset = [], [], [], 0
    for k, col in enumerate(link.findall("collision")):
        where = f"{urdf_path}: link {name!r} collision {k}"
        geom = col.find("geometry")
        if geom is None:
            continue
        T = _pose(col.find("origin"), where)
        mesh_el = geom.find("mesh")
        if mesh_el is not None:
            uri = mesh_el.get("filename", "")
            found = resolve_mesh_path(uri, urdf_path, package_paths)
            if found is None:
                raise UrdfError(f"{where}: mesh {uri!r} not found (searched robot.package_paths and the URDF's folders)")
            mesh = _load_mesh_file(found, where)
            scale = _floats(mesh_el.get("scale"), 3, "mesh scale", where) if mesh_el.get("scale") else np.ones(3)
            v = np.asarray(mesh.vertices, float) * scale
            src = str(found)
        else:
            mesh, src = _primitive(geom, where)
            if mesh is None:
                continue
            v = np.asarray(mesh.vertices, float)
        v = v @ T[:3, :3].T + T[:3, 3]
        verts.append(v)
        faces.append(np.asarray(mesh.faces, np.int64) + offset)
        offset += v.shape[0]
        sources.append(src)
    if not verts:
        return None
    return LinkGeometry(name, np.concatenate(verts), np.concatenate(faces), tuple(sources))


def _chain_elements(root: ET.Element, base: str, tip: str, where: str) -> tuple[list[ET.Element], list[ET.Element]]:
    """The joints from ``base`` to ``tip``: ``(up, down)``.

    ``down`` leads from the nearest common ancestor to the tip in order; ``up`` leads from the
    base up to that ancestor (fixed joints only: a URDF's ``base`` frame is often a child of
    ``base_link``), innermost first.
    """
    links = {el.get("name") for el in root.findall("link")}
    for which, name in (("base", base), ("tip", tip)):
        if name not in links:
            raise UrdfError(f"{where}: {which} link {name!r} is not in the file (links: {', '.join(sorted(links)[:12])})")
    parent_joint = {}
    for j in root.findall("joint"):
        child, parent = j.find("child"), j.find("parent")
        if child is None or parent is None:
            raise UrdfError(f"{where}: joint {j.get('name')!r} needs a parent and a child link")
        parent_joint[child.get("link")] = j

    def ancestry(link: str) -> list[str]:
        out = [link]
        while link in parent_joint and len(out) <= len(links):
            link = parent_joint[link].find("parent").get("link")
            out.append(link)
        return out

    base_up, tip_up = ancestry(base), ancestry(tip)
    common = next((lk for lk in tip_up if lk in base_up), None)
    if common is None:
        raise UrdfError(f"{where}: no chain of joints leads from link {base!r} to link {tip!r}")
    down = [parent_joint[lk] for lk in tip_up[: tip_up.index(common)]][::-1]
    up = [parent_joint[lk] for lk in base_up[: base_up.index(common)]]
    for j in up:
        if j.get("type") != "fixed":
            raise UrdfError(f"{where}: no chain leads from link {base!r} to link {tip!r} (the tip is not below the base; "
                            f"joint {j.get('name')!r} would be crossed backwards)")
    return up, down


def _parse_element(j: ET.Element, where_file: str) -> tuple:
    name = j.get("name", "?")
    kind = j.get("type", "")
    where = f"{where_file}: joint {name!r}"
    if kind in ("floating", "planar"):
        raise UrdfError(f"{where}: a {kind} joint inside the chain is not supported (only revolute, continuous, prismatic, fixed)")
    if kind not in _MOVABLE + ("fixed",):
        raise UrdfError(f"{where}: unknown joint type {kind!r}")
    if kind != "fixed" and j.find("mimic") is not None:
        raise UrdfError(f"{where}: a mimic joint inside the chain is not supported (its motion is another joint's)")
    T = _pose(j.find("origin"), where)
    axis = np.zeros(3)
    lo = hi = vel = 0.0
    if kind != "fixed":
        axis_el = j.find("axis")
        axis = _floats(axis_el.get("xyz") if axis_el is not None else "1 0 0", 3, "axis", where)
        norm = float(np.linalg.norm(axis))
        if norm < 1e-9:
            raise UrdfError(f"{where}: the joint axis is the zero vector")
        axis = axis / norm
        lim = j.find("limit")
        if kind == "continuous":
            lo, hi = -2 * math.pi, 2 * math.pi
        elif lim is None:
            raise UrdfError(f"{where}: a {kind} joint needs a <limit> (lower, upper, velocity)")
        else:
            lo = _float_attr(lim, "lower", 0.0, where)
            hi = _float_attr(lim, "upper", 0.0, where)
            if not lo < hi:
                raise UrdfError(f"{where}: limit lower {lo} must be below upper {hi}")
        vel = _float_attr(lim, "velocity", None, where) if lim is not None else None
        if vel is None or vel <= 0:
            raise UrdfError(f"{where}: the joint needs a positive <limit velocity>, got {vel}")
    return name, kind, T, axis, lo, hi, vel, j.find("child").get("link")


def load_urdf(
    path: str | Path, base_link: str, tip_link: str, *, package_paths: tuple[str | Path, ...] = ()
) -> UrdfChain:
    """Read the chain from ``base_link`` to ``tip_link`` and its links' collision meshes.

    Parameters
    ----------
    path : a ``.urdf`` or ``.xacro`` file
    base_link, tip_link : link names
    package_paths : folders ``package://`` URIs are resolved against (before the URDF's own)

    Returns
    -------
    UrdfChain

    Raises
    ------
    UrdfError
        Unreadable file or XML, unknown links, no chain between them, a floating, planar or
        mimic joint inside the chain, a non-finite or missing value, a missing or unreadable
        collision mesh.
    """
    path = Path(path)
    text = _read_text(path)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise UrdfError(f"{path}: not valid XML: {exc}") from None
    if root.tag != "robot":
        raise UrdfError(f"{path}: the root element is <{root.tag}>, not <robot>")
    up, down = _chain_elements(root, base_link, tip_link, str(path))
    elements = [_parse_element(j, str(path)) for j in down]
    if up:  # the base is a fixed child of the chain's start: one fixed element goes up to it
        T_up = np.eye(4)
        for j in up:
            T_up = _pose(j.find("origin"), f"{path}: joint {j.get('name')!r}") @ T_up
        start = up[-1].find("parent").get("link")
        elements.insert(0, (f"{base_link}->{start}", "fixed", np.linalg.inv(T_up), np.zeros(3), 0.0, 0.0, 0.0, start))
    if not any(e[1] != "fixed" for e in elements):
        raise UrdfError(f"{path}: the chain from {base_link!r} to {tip_link!r} has no movable joint")
    movable = [e for e in elements if e[1] != "fixed"]
    dof_index, k = [], 0
    for e in elements:
        dof_index.append(-1 if e[1] == "fixed" else k)
        k += e[1] != "fixed"
    by_name = {el.get("name"): el for el in root.findall("link")}
    pkg = tuple(Path(p) for p in package_paths)
    chain_links = [base_link] + [e[7] for e in elements]
    geometry = tuple(g for g in (_link_geometry(by_name[n], path, pkg) for n in chain_links) if g is not None)
    return UrdfChain(
        name=root.get("name", path.stem),
        path=str(path),
        sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(),
        base_link=base_link,
        tip_link=tip_link,
        element_names=tuple(e[0] for e in elements),
        element_child=tuple(e[7] for e in elements),
        origins=np.stack([e[2] for e in elements]),
        axes=np.stack([e[3] for e in elements]),
        kinds=tuple("revolute" if e[1] == "continuous" else e[1] for e in elements),
        dof_index=np.asarray(dof_index, np.int64),
        joint_names=tuple(e[0] for e in movable),
        q_min=np.array([e[4] for e in movable]),
        q_max=np.array([e[5] for e in movable]),
        qd_max=np.array([e[6] for e in movable]),
        geometry=geometry,
    )


def root_link(path: str | Path) -> str:
    """The link of a URDF that is no joint's child (the tree's root)."""
    path = Path(path)
    try:
        root = ET.fromstring(_read_text(path))
    except ET.ParseError as exc:
        raise UrdfError(f"{path}: not valid XML: {exc}") from None
    children = {c.get("link") for c in root.iter("child")}
    roots = [el.get("name") for el in root.findall("link") if el.get("name") not in children]
    if len(roots) != 1:
        raise UrdfError(f"{path}: {len(roots)} root links ({', '.join(roots[:5])}): name robot.base_link")
    return roots[0]


# ----------------------------------------------------------------------------- kinematics


def _axis_motion(axis: np.ndarray, kind: str, value: np.ndarray) -> np.ndarray:
    """(..., 4, 4) motion of a joint about/along its unit ``axis`` by ``value`` (...,)."""
    T = np.zeros(value.shape + (4, 4))
    T[..., 3, 3] = 1.0
    if kind == "prismatic":
        T[..., 0, 0] = T[..., 1, 1] = T[..., 2, 2] = 1.0
        T[..., :3, 3] = value[..., None] * axis
        return T
    x, y, z = axis
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    s, c = np.sin(value)[..., None, None], np.cos(value)[..., None, None]
    T[..., :3, :3] = np.eye(3) + s * K + (1 - c) * (K @ K)
    return T


def chain_frames(chain: UrdfChain, q: np.ndarray) -> np.ndarray:
    """Every link frame along the chain in the base link's frame.

    Parameters
    ----------
    q : (..., n) float, rad (m for prismatic joints)

    Returns
    -------
    (..., k + 1, 4, 4) float, m: the base (identity), then each element's child link.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (chain.dof,):
        raise ValueError(f"joint values must have shape (..., {chain.dof}), got {q.shape}")
    lead = q.shape[:-1]
    out = np.empty(lead + (len(chain.kinds) + 1, 4, 4))
    T = np.broadcast_to(np.eye(4), lead + (4, 4))
    out[..., 0, :, :] = T
    for e, kind in enumerate(chain.kinds):
        T = T @ chain.origins[e]
        if kind != "fixed":
            T = T @ _axis_motion(chain.axes[e], kind, q[..., chain.dof_index[e]])
        out[..., e + 1, :, :] = T
    return out


def chain_fk(chain: UrdfChain, q: np.ndarray) -> np.ndarray:
    """``T_base_tip`` of joint values (..., n) -> (..., 4, 4), m."""
    return chain_frames(chain, q)[..., -1, :, :]


def joint_axes_at(chain: UrdfChain, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each movable joint's axis and a point on it in the base frame, from :func:`chain_frames`.

    Returns ``(directions (..., n, 3) unit, points (..., n, 3) m)``.  The joint frame of
    element e is its child's frame (a joint turns about an axis through its own origin).
    """
    movable = np.flatnonzero(chain.dof_index >= 0)
    F = frames[..., movable + 1, :, :]  # (..., n, 4, 4) child frames
    w = np.einsum("...nij,nj->...ni", F[..., :3, :3], chain.axes[movable])
    return w, F[..., :3, 3]


def chain_jacobian(chain: UrdfChain, q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian of the tip in the base frame: (..., n) -> (..., 6, n).

    Rows 0-2: linear velocity (m/s per rad/s or per m/s), rows 3-5: angular velocity.
    """
    frames = chain_frames(chain, q)
    w, p = joint_axes_at(chain, frames)
    tip = frames[..., -1, :3, 3]
    movable = np.flatnonzero(chain.dof_index >= 0)
    prismatic = np.array([chain.kinds[e] == "prismatic" for e in movable])
    lin = np.where(prismatic[:, None], w, np.cross(w, tip[..., None, :] - p))
    ang = np.where(prismatic[:, None], 0.0, w)
    return np.swapaxes(np.concatenate([lin, ang], axis=-1), -1, -2)
