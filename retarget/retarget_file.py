"""Hand-state files (``teleop track`` output, the DESIGN.md contract) to robot joint commands, one
JSON object per frame: the offline counterpart of the live pipeline's retargeting stage."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tracker.errors import InputError
from tracker.hand_state import STATUSES, drives_robot

from retarget.retargeter import Retargeter


def retarget_file(src: str | Path, out: str | Path, rt: Retargeter) -> dict:
    """Every record of ``src`` through the (stateful) retargeter, in order, to ``out``. A record with
    status ``lost`` or no θ is retargeted as missing (the retargeter holds). A line that is not a
    hand-state record is an error naming the file, the line and the field."""
    src, out = Path(src), Path(out)
    if not src.is_file():
        raise InputError(f"hand-state file not found: {src}")
    out.parent.mkdir(parents=True, exist_ok=True)
    n = held = 0
    with open(src) as fin, open(out, "w") as fout:
        for lineno, line in enumerate(fin, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                status = rec.get("status")
                theta = None if rec.get("theta") is None else np.asarray(rec["theta"], float)
                t_ns = int(rec.get("t_ns", 0))
            except (ValueError, TypeError, AttributeError) as e:
                raise InputError(f"{src}:{lineno}: not a hand-state record ({e})") from e
            if status not in STATUSES:
                raise InputError(f"{src}:{lineno}: field 'status' must be one of {', '.join(STATUSES)}, got {status!r}")
            if theta is not None and theta.shape != (28,):
                raise InputError(f"{src}:{lineno}: field 'theta' must hold 28 numbers")
            if not drives_robot(status):
                theta = None  # init and lost: the robot holds its last command
            r = rt.step(theta, None, t_ns / 1e9)
            held += r.status == "held"
            fout.write(json.dumps({"frame": rec.get("frame", n), "t_ns": t_ns, "status": r.status,
                                   "joint_names": rt.robot.actuated, "q": np.round(r.q, 6).tolist(),
                                   "alpha_r": None if r.alpha_r is None else np.round(r.alpha_r, 6).tolist(),
                                   "reason": r.reason, "us": round(r.us, 1)}) + "\n")
            n += 1
    return {"out": str(out), "frames": n, "held": held, "hand": rt.robot.name, "filter_lag_ms": round(rt.lag_ms, 1)}
