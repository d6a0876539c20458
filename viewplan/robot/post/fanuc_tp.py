"""FANUC TP as ASCII (``.ls``), the text form FANUC's offline tools (maketp) compile.

``/MN`` holds the program: ``UFRAME_NUM``/``UTOOL_NUM`` (frame 0, tool 1; the tool's values
are written as remarks to be taught into UTOOL[1]: a ``.ls`` selects frames, it does not
define them), the setup message as ``MESSAGE[]`` lines and ``PAUSE`` (the operator confirms
by starting again), ``J P[n] pct% FINE`` per waypoint (exact stops, the planned speed as a
percentage of the axis limits; the move of unknown start at
:data:`~viewplan.robot.post.conventions.SLOW_FRACTION`), ``DO[n]=ON``, ``WAIT t(sec)``,
``DO[n]=OFF`` per stop, and before a leg that could not be planned ``MESSAGE[]`` lines and
``ABORT``.  ``/POS`` holds every position in joint representation (``J1``..``J6`` in
degrees in FANUC's convention: J3 against the horizontal, ``J3 = q3 - q2``; the turntable as
``E1``).  Values carry 5 decimals (FANUC's pendant shows 3).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from viewplan.robot.post.base import Move, PostProcessor, ascii_text, identifier

__all__ = ["FanucTPPost", "MESSAGE_CHARS", "REMARK_CHARS"]

#: characters of one MESSAGE[] line and of one remark (``!``)
MESSAGE_CHARS = 24
REMARK_CHARS = 32
#: FANUC program names: 8 characters on every controller generation
PROGRAM_NAME_CHARS = 8
_FORBIDDEN = "\"\\[];'!"


def _chunks(text: str, size: int) -> list[str]:
    words, out, cur = text.split(), [], ""
    for w in words:
        w = w[:size]
        if cur and len(cur) + 1 + len(w) > size:
            out.append(cur)
            cur = w
        else:
            cur = f"{cur} {w}" if cur else w
    return out + ([cur] if cur else [])


class FanucTPPost(PostProcessor):
    """FANUC TP writer (see the module docstring)."""

    suffix = ".ls"

    def __init__(self, program, options):
        super().__init__(program, options)
        k = program["setup"]["index"]
        self.name = identifier(f"VPS{k}", limit=PROGRAM_NAME_CHARS, upper=True)
        self.positions: list[str] = []

    def _line(self, text: str) -> None:
        self.lines.append(text)

    def start(self) -> None:
        t = self.program["totals"]
        self.comment(f"viewplan {self.program['robot']['model']} {t['stops']} stops {t['cycle_time_s']:.1f} s")
        self.comment(f"part {self.options.part_name}")

    def comment(self, text: str) -> None:
        for chunk in _chunks(ascii_text(text, forbidden=_FORBIDDEN), REMARK_CHARS):
            self._line(f"  ! {chunk} ;")

    def tool(self, T_flange_cam_mm) -> None:
        T = np.asarray(T_flange_cam_mm, float)
        r, p, w = Rotation.from_matrix(T[:3, :3]).as_euler("ZYX", degrees=True)
        self.comment("teach UTOOL[1] (mm, deg):")
        self.comment(f"X {T[0, 3]:.3f} Y {T[1, 3]:.3f} Z {T[2, 3]:.3f}")
        self.comment(f"W {w:.3f} P {p:.3f} R {r:.3f}")
        self._line("  UFRAME_NUM=0 ;")
        self._line("  UTOOL_NUM=1 ;")

    def frame(self, T_base_part_mm) -> None:
        T = np.asarray(T_base_part_mm, float)
        self.comment(f"setup {self.program['setup']['index']} part origin (mm):")
        self.comment(f"X {T[0, 3]:.3f} Y {T[1, 3]:.3f} Z {T[2, 3]:.3f}")

    def _message(self, lines) -> None:
        for chunk in _chunks(ascii_text(" ".join(lines), forbidden=_FORBIDDEN), MESSAGE_CHARS):
            self._line(f"  MESSAGE[{chunk}] ;")

    def confirm(self, lines) -> None:
        self._message(lines)
        self._line("  PAUSE ;")

    def joint_move(self, move: Move) -> None:
        q = np.asarray(move.q_rad, float)
        j = self.convention.to_controller_deg(q)
        n = len(self.positions) + 1
        pct = max(1, min(100, int(math.ceil(100.0 * move.speed_fraction - 1e-9))))
        self._line(f"J P[{n}] {pct}% FINE ;")
        vals = [f"J{i + 1}= {v:.5f} deg" for i, v in enumerate(j)]
        if q.shape[0] == 7:
            vals.append(f"E1= {math.degrees(q[6]):.5f} deg")
        rows = ",\t".join(vals[:3]) + ",\n\t" + ",\t".join(vals[3:])
        self.positions.append(f"P[{n}]{{\n   GP1:\n\tUF : 0, UT : 1,\n\t{rows}\n}};")

    def trigger(self, on: bool) -> None:
        self._line(f"  DO[{int(self.options.trigger_output)}]={'ON' if on else 'OFF'} ;")

    def dwell(self, seconds: float) -> None:
        self._line(f"  WAIT {float(seconds):.2f}(sec) ;")

    def halt(self, lines) -> None:
        self.comment("HALT: next leg unplannable")
        self._message(lines)
        self._line("  ABORT ;")

    def end(self) -> None:
        pass

    def _attr(self) -> list[str]:
        k = self.program["setup"]["index"]
        comment = ascii_text(f"viewplan setup {k}", forbidden=_FORBIDDEN, limit=16)
        return [f"/PROG  {self.name}", "/ATTR", "OWNER\t\t= MNEDITOR;", f'COMMENT\t\t= "{comment}";', "PROG_SIZE\t= 0;",
                "FILE_NAME\t= ;", "VERSION\t\t= 0;", f"LINE_COUNT\t= {len(self.lines)};", "MEMORY_SIZE\t= 0;",
                "PROTECT\t\t= READ_WRITE;", "TCD:  STACK_SIZE\t= 0,", "      TASK_PRIORITY\t= 50,", "      TIME_SLICE\t= 0,",
                "      BUSY_LAMP_OFF\t= 0,", "      ABORT_REQUEST\t= 0,", "      PAUSE_REQUEST\t= 0;",
                "DEFAULT_GROUP\t= 1,*,*,*,*;", "CONTROL_CODE\t= 00000000 00000000;"]

    def files(self) -> dict[str, str]:
        body = []
        for i, ln in enumerate(self.lines, start=1):
            body.append(f"{i:4d}:{ln}" if ln.startswith("J ") else f"{i:4d}:{ln}")
        text = [*self._attr(), "/MN", *body, "/POS", *self.positions, "/END"]
        return {self.name + ".ls": "\n".join(text) + "\n"}
