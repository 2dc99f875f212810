"""Benchmark: our retargeter against dex-retargeting's vector optimiser (the peer most teleop systems
use), on the same URDFs and the same real human motion (621 MediaPipe frames, lightly smoothed, the
same input for both).

Per hand, one JSON line (contract): {"bench": "retarget", "hand", "ours_ms": {median, p95},
"dex_retargeting_ms": {median, p95}, "speedup", "fingertip_error_mm": {ours, dex_retargeting}} plus the
fingertip-direction error and the linear synergy map's time alone.

Errors are measured the same way for both, against the human data itself: each human fingertip
vector (wrist → tip, in the palm axes computed from the keypoints) turned into the robot palm frame
and scaled (the hand config's scale) gives a target; position error = |robot tip − target|,
direction error = the angle between the robot's (wrist point → tip) and the target's direction.
dex-retargeting runs in its own environment (.venv-bench, `make bench-env`); without it the peer's
fields are null.

Run: .venv/bin/python benchmarks/retarget.py
"""
from __future__ import annotations

import sys
from pathlib import Path

# This file's name is the package's: run as a script, its folder must not shadow `retarget`.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import json  # noqa: E402
import subprocess
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.ndimage import gaussian_filter1d  # noqa: E402

from retarget.retargeter import Retargeter  # noqa: E402
from tracker.fit.keypoint_fit import _palm_frame, fit_keypoints  # noqa: E402
from tracker.paths import REPO_ROOT, shared_path  # noqa: E402
from tracker.stats import summary  # noqa: E402

HANDS = {"allegro": "allegro_right", "shadow": "shadow_right", "inspire": "inspire_right"}  # dex name: our config
TIPS = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "pinky": 20}
REFINE = int(__import__("os").environ["RETARGET_REFINE"]) if "RETARGET_REFINE" in __import__("os").environ else None
PEER_PY = REPO_ROOT / ".venv-bench" / "bin" / "python"


def _stats(a) -> dict:
    return summary(a, ("median", "p95"), digits=4)


def _errors(rt: Retargeter, qs: np.ndarray, kp: np.ndarray) -> tuple[float, float]:
    h, tm = rt.robot, rt.targets
    pos, ang = [], []
    for q, k in zip(qs, kp):
        R = _palm_frame(k)
        v = (k[[TIPS[f] for f in h.human_fingers]] - k[0]) @ R  # data's own palm axes
        target = tm.targets(v)
        tips = h.fingertips(q)
        pos.append(np.linalg.norm(tips - target, axis=1).mean())
        a, b = tips - tm.offset, target - tm.offset
        c = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        ang.append(np.degrees(np.arccos(np.clip(c, -1, 1))).mean())
    return float(np.mean(pos)) * 1000, float(np.mean(ang))


def _peer(robot: str, kp: np.ndarray, names: list[str]) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    if not PEER_PY.exists():
        return None, None, "no .venv-bench (make bench-env)"
    with tempfile.TemporaryDirectory() as d:
        kp_path, out = Path(d) / "kp.npy", Path(d) / "out.npz"
        np.save(kp_path, kp)
        r = subprocess.run([str(PEER_PY), str(Path(__file__).with_name("_dex_peer.py")), str(shared_path("data", "urdf")),
                            robot, str(kp_path), str(out)], capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            return None, None, f"peer failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}"
        z = np.load(out)
        jn = [str(x) for x in z["joint_names"]]
        q = z["q"][:, [jn.index(n) for n in names]]  # the actuated joints, in our order
        return q, z["ms"], ""


def main() -> None:
    kp_path = shared_path("data", "postures", "mediapipe_right_hand_621.npy")
    if not kp_path.is_file() or not shared_path("data", "urdf").is_dir():
        print(json.dumps({"bench": "retarget", "skipped": "shared data not present"}))
        return
    kp = gaussian_filter1d(np.load(kp_path).astype(float), 1.0, axis=0, mode="nearest")
    theta = fit_keypoints(kp).theta  # the human posture as the tracker would give it
    for robot, cfg_name in HANDS.items():
        rt = Retargeter(REPO_ROOT / "configs" / "hands" / f"{cfg_name}.yaml", refine=REFINE, cutoff_hz=0)
        lin = Retargeter(REPO_ROOT / "configs" / "hands" / f"{cfg_name}.yaml", refine=0, cutoff_hz=0)
        ours_q, ours_ms, lin_us = [], [], []
        rt.solve(theta[0])
        for th in theta:
            t = time.perf_counter()
            q, _ = rt.solve(th)
            ours_ms.append((time.perf_counter() - t) * 1000)
            rt.q_raw = q  # warm start, as the stateful wrapper does
            ours_q.append(q)
            alpha = lin.basis.to_alpha(th)
            t = time.perf_counter()
            lin.solve(th, alpha)
            lin_us.append((time.perf_counter() - t) * 1e6)
        ours_q = np.array(ours_q)
        e_pos, e_dir = _errors(rt, ours_q, kp)
        peer_q, peer_ms, why = _peer(robot, kp, rt.robot.actuated)
        line = {"bench": "retarget", "hand": cfg_name, "frames": len(theta), "ours_ms": _stats(ours_ms),
                "dex_retargeting_ms": _stats(peer_ms) if peer_ms is not None else None,
                "speedup": round(float(np.median(peer_ms) / np.median(ours_ms)), 2) if peer_ms is not None else None,
                "fingertip_error_mm": {"ours": round(e_pos, 2), "dex_retargeting": None},
                "fingertip_direction_error_deg": {"ours": round(e_dir, 2), "dex_retargeting": None},
                "linear_map_us": _stats(lin_us), "refine_iterations": rt.refine}
        if peer_q is not None:
            p_pos, p_dir = _errors(rt, peer_q, kp)
            line["fingertip_error_mm"]["dex_retargeting"] = round(p_pos, 2)
            line["fingertip_direction_error_deg"]["dex_retargeting"] = round(p_dir, 2)
        else:
            line["peer"] = why
        print(json.dumps(line))


if __name__ == "__main__":
    main()
