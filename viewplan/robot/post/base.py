"""The post-processor interface: the verbs every controller writer has, and the one walk over a tour.

A writer is a :class:`PostProcessor`: ``start`` and ``end``, ``tool`` and ``frame``,
``joint_move`` and ``linear_move``, ``speed_zone``, ``trigger``, ``dwell``, ``confirm`` (a
blocking message the operator acknowledges), ``halt`` (a message, then nothing moves) and
``comment``.  :func:`write_program` walks a ``robot_program.json`` document
(:func:`viewplan.robot.program.build_program`) through those verbs in one order for every
language, so that what differs between controllers is only how each verb is spelt:

1. ``start``, the header comments, ``tool`` (the camera in the flange frame) and ``frame``
   (the part's setup in the base frame);
2. ``confirm``: the setup's number, its placement and its sheet; the operator confirms the
   part is clamped so;
3. the one move whose start is unknown, slowly (:data:`SLOW_FRACTION` of the axis limits), to
   home (or, in a program planned without home, to the first stop);
4. every planned leg's waypoints as joint moves timed as planned, exact stops (no blending:
   the checked motion is the straight joint segment between waypoints), and at every stop
   ``trigger`` on, ``dwell``, ``trigger`` off;
5. at the first leg that could not be planned collision-free: ``halt`` with a message naming
   it, and nothing after it; otherwise the closing leg (back to home) and ``end``.
"""

from __future__ import annotations

import math
import unicodedata
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from viewplan.robot.post.conventions import SLOW_FRACTION, Convention, program_convention
from viewplan.robot.timing import synchronised_speed

__all__ = ["Move", "PostOptions", "PostProcessor", "write_program", "arm_axes", "ascii_text", "identifier", "legs_in_order",
           "halt_message", "setup_message"]


@dataclass(frozen=True)
class Move:
    """One joint move as the plan has it.

    Attributes
    ----------
    q_rad : (d,) float, planner joints, rad (d = 7: the turntable last)
    time_s : float or None, the planned segment time (None: the slow move of unknown start)
    speed_fraction : float, the leading axis's speed as a fraction of its limit (0..1]
    v_rad_s, a_rad_s2 : float, speed and acceleration of the leading joint (URScript's movej)
    kind : "unknown_start" or "planned"
    zone : "fine" (exact stop)
    """

    q_rad: np.ndarray
    time_s: float | None
    speed_fraction: float
    v_rad_s: float
    a_rad_s2: float
    kind: str = "planned"
    zone: str = "fine"


@dataclass(frozen=True)
class PostOptions:
    """What the program needs beyond the plan.

    Attributes
    ----------
    name : str, the program's name before each language makes an identifier of it
    part_name : str, the part (file stem), for the messages
    sheet : str, the setup sheet's file name, for the setup message
    dwell_s : float, s, the stop at each viewpoint
    trigger_line, trigger_reset_line : str, URScript lines around the dwell
    trigger_output : int, the digital output that fires the camera (RAPID, KRL, TP)
    rapid_trigger_signal : str, RAPID's name of that output
    camera_mass_kg : float, kg, the tool's load (RAPID tooldata)
    krl_points_per_module : int, most motion points in one KRL module before the tour is split
    """

    name: str = "viewplan_program"
    part_name: str = "part"
    sheet: str = "setup_sheet.png"
    dwell_s: float = 0.0
    trigger_line: str = "set_standard_digital_out(0, True)"
    trigger_reset_line: str = "set_standard_digital_out(0, False)"
    trigger_output: int = 1
    rapid_trigger_signal: str = "doCamTrigger"
    camera_mass_kg: float = 1.0
    krl_points_per_module: int = 1000
    extra: dict = field(default_factory=dict)


class PostProcessor:
    """The verbs of a controller writer; each subclass spells them in its language.

    ``files()`` returns the written program as {file name: text}.
    """

    #: file name suffix of the main program
    suffix = ".txt"

    def __init__(self, program: dict, options: PostOptions):
        self.program = program
        self.options = options
        self.convention: Convention = program_convention(program)
        self.lines: list[str] = []

    def start(self) -> None:
        raise NotImplementedError

    def end(self) -> None:
        raise NotImplementedError

    def comment(self, text: str) -> None:
        raise NotImplementedError

    def tool(self, T_flange_cam_mm: np.ndarray) -> None:
        raise NotImplementedError

    def frame(self, T_base_part_mm: np.ndarray) -> None:
        raise NotImplementedError

    def speed_zone(self, move: Move) -> None:
        """Set speed and zone before ``joint_move`` where the language keeps them as state."""

    def joint_move(self, move: Move) -> None:
        raise NotImplementedError

    def linear_move(self, T_base_flange_mm: np.ndarray, speed_mm_s: float) -> None:
        raise NotImplementedError(f"{type(self).__name__} writes joint moves only")

    def trigger(self, on: bool) -> None:
        raise NotImplementedError

    def dwell(self, seconds: float) -> None:
        raise NotImplementedError

    def confirm(self, lines: list[str]) -> None:
        raise NotImplementedError

    def halt(self, lines: list[str]) -> None:
        raise NotImplementedError

    def stop_reached(self, stop: int) -> None:
        """Called on arrival at a stop (before the trigger)."""
        self.comment(f"stop {stop} viewpoint {self.program['stops'][stop]['viewpoint_id']}")

    def files(self) -> dict[str, str]:
        return {self.options.name + self.suffix: "\n".join(self.lines) + "\n"}


def ascii_text(text: str, *, forbidden: str = "\"\\", limit: int | None = None) -> str:
    """Printable ASCII: accents dropped (NFKD), other non-ASCII and ``forbidden`` characters as spaces."""
    plain = unicodedata.normalize("NFKD", str(text)).encode("ascii", "ignore").decode("ascii")
    clean = "".join(c if 32 <= ord(c) < 127 and c not in forbidden else " " for c in plain)
    clean = " ".join(clean.split())
    return clean if limit is None else clean[:limit]


def identifier(text: str, *, limit: int, upper: bool = False, prefix: str = "vp") -> str:
    """An identifier every language here accepts: ASCII letters, digits and ``_``, a letter first."""
    plain = ascii_text(text, forbidden="")
    ident = "".join(c if c.isalnum() else "_" for c in plain).strip("_")
    while "__" in ident:
        ident = ident.replace("__", "_")
    if not ident or not ident[0].isalpha():
        ident = f"{prefix}_{ident}".rstrip("_")
    ident = ident[:limit].rstrip("_")
    return ident.upper() if upper else ident


def legs_in_order(program: dict) -> Iterator[tuple[dict | None, int | None]]:
    """(leg dict, arriving stop or None for the closing leg) in execution order (leg None: a tour without home's first stop)."""
    for s in program["stops"]:
        yield s["leg"], s["stop"]
    if program["closing_leg"] is not None:
        yield program["closing_leg"], None


def setup_message(program: dict, options: PostOptions) -> list[str]:
    """The setup's lines for the blocking message at the start: which clamping the program expects."""
    s = program["setup"]
    rpy = ", ".join(f"{v:.1f}" for v in s["part_rpy_deg"])
    pos = ", ".join(f"{v:.1f}" for v in s["part_position_mm"])
    return [
        f"Part {options.part_name}: setup {s['index']}",
        f"clamp as on sheet {options.sheet}",
        f"rpy {rpy} deg",
        f"at {pos} mm",
        "Confirm, then the arm moves slowly home",
    ]


def halt_message(program: dict, leg: dict, stop: int | None) -> list[str]:
    """The lines of the message before a leg that could not be planned collision-free."""
    n = len(program["stops"])
    back = "back home" if program["robot"]["home_joints_rad"] is not None else "back to the start"
    where = f"{back} (closing leg)" if stop is None else f"to stop {stop} (viewpoint {program['stops'][stop]['viewpoint_id']})"
    reached = stop if stop is not None else n
    return [
        f"viewplan: leg {where}",
        "could not be planned collision-free",
        f"({leg['detail']})." if leg.get("detail") else "(no detail).",
        f"Halted; {reached} of {n} stops measured.",
        "Re-plan; do not jog along it.",
    ]


def arm_axes(program: dict) -> int:
    """The arm's joints in a ``robot_program.json`` document (6, or 7 for a redundant arm; a turntable not counted)."""
    return len(program["robot"]["v_max_rad_s"]) - (1 if program["robot"].get("turntable") is not None else 0)


def _limits(program: dict) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(program["robot"]["v_max_rad_s"], float), np.asarray(program["robot"]["a_max_rad_s2"], float)


def _planned_move(w0: np.ndarray, w1: np.ndarray, t: float, v: np.ndarray, a: np.ndarray, arm: int) -> Move:
    d = np.abs(w1 - w0)
    frac = float(np.max(d / (max(t, 1e-9) * v))) if d.size else 0.0
    vs, acc = synchronised_speed(w0[:arm], w1[:arm], v[:arm], a[:arm])
    return Move(q_rad=w1, time_s=float(t), speed_fraction=min(max(frac, 0.01), 1.0), v_rad_s=vs, a_rad_s2=acc)


def unknown_start_move(program: dict) -> Move:
    """The slow move to home (or to the first stop of a tour planned without home)."""
    v, a = _limits(program)
    arm = arm_axes(program)
    home = program["robot"]["home_joints_rad"]
    if home is None:
        s = program["stops"][0]
        q = list(s["joints_rad"]) + ([math.radians(s["turntable_deg"])] if s["turntable_deg"] is not None else [])
    else:
        q = home
    return Move(q_rad=np.asarray(q, float), time_s=None, speed_fraction=SLOW_FRACTION,
                v_rad_s=SLOW_FRACTION * float(np.min(v[:arm])), a_rad_s2=SLOW_FRACTION * float(np.min(a[:arm])),
                kind="unknown_start")


def _leg_moves(leg: dict, v: np.ndarray, a: np.ndarray, arm: int) -> list[Move]:
    wps = np.asarray(leg["waypoints_rad"], float)
    times = np.diff(np.asarray(leg["waypoint_times_s"], float))
    return [_planned_move(w0, w1, t, v, a, arm) for w0, w1, t in zip(wps[:-1], wps[1:], times)]


def write_program(program: dict, post: PostProcessor) -> dict[str, str]:
    """Walk ``program`` through ``post``'s verbs (see the module docstring); returns its files."""
    v, a = _limits(program)
    post.start()
    post.tool(np.asarray(program["robot"]["T_flange_cam_mm"], float))
    post.frame(np.asarray(program["T_base_part_mm"], float))
    post.confirm(setup_message(program, post.options))
    first = unknown_start_move(program)
    target = "home" if program["robot"]["home_joints_rad"] is not None else "the first stop"
    post.comment(f"the one move whose start is unknown: slowly to {target}")
    post.speed_zone(first)
    post.joint_move(first)
    for leg, stop in legs_in_order(program):
        if leg is not None and leg["status"] == "failed":
            post.halt(halt_message(program, leg, stop))
            break  # nothing after the halt moves
        if leg is not None:
            for move in _leg_moves(leg, v, a, arm_axes(program)):
                post.speed_zone(move)
                post.joint_move(move)
        if stop is not None:
            post.stop_reached(stop)
            post.trigger(True)
            post.dwell(post.options.dwell_s)
            post.trigger(False)
    post.end()
    return post.files()
