"""Named hand postures (22 angles, radians): grasps and gestures by name, for the tracker's
initialisation hypotheses, the scripted synthetic motion and ``teleop mesh --gesture``."""
from __future__ import annotations

import numpy as np

from tracker.model.hand_model import FINGERS, POSTURE_NAMES


def _posture(**deg: float) -> np.ndarray:
    q = np.zeros(22)
    for k, v in deg.items():
        q[POSTURE_NAMES.index(k)] = np.radians(v)
    return q


def _fingers(mcp: float, pip: float, dip: float, which=FINGERS[1:]) -> dict:
    out = {}
    for f in which:
        out[f"{f}_mcp_flex"] = mcp
        out[f"{f}_pip_flex"] = pip
        out[f"{f}_dip_flex"] = dip
    return out


#: Named postures (22 angles, radians): the grasps and gestures of the scripted motion.
GESTURES: dict[str, np.ndarray] = {
    "open": _posture(thumb_cmc_abd=5),
    "spread": _posture(index_mcp_abd=12, ring_mcp_abd=-8, pinky_mcp_abd=-15, thumb_cmc_abd=20, thumb_cmc_flex=-10),
    "relaxed": _posture(**_fingers(20, 25, 10), thumb_cmc_flex=10, thumb_mcp_flex=10),
    "fist": _posture(**_fingers(80, 95, 60), thumb_cmc_flex=40, thumb_mcp_flex=45, thumb_ip_flex=30, thumb_cmc_abd=10),
    "point": _posture(**_fingers(80, 95, 60, FINGERS[2:]), thumb_cmc_flex=35, thumb_mcp_flex=40, thumb_ip_flex=25),
    "victory": _posture(**_fingers(80, 95, 60, ("ring", "pinky")), index_mcp_abd=12, middle_mcp_abd=-5,
                        thumb_cmc_flex=35, thumb_mcp_flex=40, thumb_ip_flex=25),
    "pinch": _posture(index_mcp_flex=45, index_pip_flex=45, index_dip_flex=20, thumb_cmc_flex=30,
                      thumb_mcp_flex=20, thumb_ip_flex=15, thumb_cmc_abd=20, **_fingers(20, 20, 10, ("middle", "ring", "pinky"))),
    "cylinder": _posture(**_fingers(50, 60, 30), thumb_cmc_flex=25, thumb_mcp_flex=20, thumb_cmc_abd=25),
    "thumbs_up": _posture(**_fingers(85, 95, 60), thumb_cmc_abd=25, thumb_cmc_flex=-15),
    "ok": _posture(index_mcp_flex=50, index_pip_flex=55, index_dip_flex=35, thumb_cmc_flex=30,
                   thumb_mcp_flex=25, thumb_ip_flex=20, thumb_cmc_abd=15, ring_mcp_abd=-5, pinky_mcp_abd=-10),
}
