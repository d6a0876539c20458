"""Recording of the diagnosis: the uncovered faces, one layer per reason."""

from __future__ import annotations

import numpy as np
import rerun as rr

from rerun_blueprints.paths import Paths
from tasks import store
from tasks.recording._common import Ref, _soup
from tasks.recording.context import with_stages
from viewplan.constants import DIAGNOSIS_SLUGS

#: diagnosis code (`viewplan.constants.DIAGNOSIS_*`) -> colour of its layer
_DIAGNOSIS_COLORS = {
    0: (205, 205, 205),
    1: (60, 110, 220),
    2: (40, 190, 200),
    3: (210, 60, 190),
    4: (245, 150, 30),
    5: (220, 40, 40),
}


def log_diagnosis(rec: rr.RecordingStream, part: Ref, diagnosis: Ref) -> None:
    """Why faces are not covered: one static colour layer per reason, and area per reason.

    ``world/diagnosis/<slug>`` (`DIAGNOSIS_SLUGS`, covered faces in light grey)
    and the bar chart ``plots/diagnosis/area_by_reason`` (mm^2, index = code).

    Parameters
    ----------
    rec : the run's recording stream
    part : the ``part`` artifact
    diagnosis : the ``diagnosis`` artifact, ``reason`` (f,) uint8 per face
    """
    p = store.read_artifact(part, ["vertices", "faces", "face_area"])
    reason = np.asarray(store.read_artifact(diagnosis, ["reason"])["reason"], dtype=np.int64)
    if reason.size != p["faces"].shape[0]:
        raise ValueError(f"diagnosis has {reason.size} reasons for {p['faces'].shape[0]} faces")
    for code in np.unique(reason):
        code = int(code)
        pos, nrm = _soup(p["vertices"], p["faces"], np.flatnonzero(reason == code))
        color = _DIAGNOSIS_COLORS.get(code, (128, 128, 128))
        rec.log(Paths.diagnosis(DIAGNOSIS_SLUGS.get(code, f"reason_{code}")),
                rr.Mesh3D(vertex_positions=pos, vertex_normals=nrm, albedo_factor=color), static=True, strict=True)
    area = np.bincount(reason, weights=p["face_area"], minlength=len(DIAGNOSIS_SLUGS))
    rec.log(Paths.DIAGNOSIS_PLOT, rr.BarChart(area, color=(220, 120, 60)), static=True, strict=True)


#: stage -> logger(rec, ref, context)
LOGGERS = {"diagnosis": with_stages("part", fn=log_diagnosis)}
