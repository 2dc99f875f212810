"""Benchmark: our retargeter against dex-retargeting's vector optimiser (the peer most teleop systems
use), on the same URDFs and the same real human motion (621 MediaPipe frames, lightly smoothed, the
same input for both).

Per hand, one JSON line (contract): {"bench": "retarget", "hand", "ours_ms": {median, p95},
"dex_retargeting_ms": {median, p95}, "speedup", "fingertip_error_mm": {ours, dex_retargeting}} plus the
fingertip-direction error and the linear synergy map's time alone. Timing under load: the peer runs
in its own process, served block by block (benchmarks/_dex_peer.py), and the two time blocks of
BLOCK frames in turn (which goes first alternating), PASSES times over the motion: ``speedup`` is
the median over blocks of the peer's block median over ours, ``speedup_range`` its min and max.

Errors are measured the same way for both, against the human data itself: each human fingertip
vector (wrist → tip, in the palm axes computed from the keypoints) turned into the robot palm frame
and scaled (the hand config's scale) gives a target; position error = |robot tip − target|,
direction error = the angle between the robot's (wrist point → tip) and the target's direction.
dex-retargeting runs in its own environment (.venv-bench, `make bench-env`); without it the peer's
fields are null.

Per hand also one {"bench": "retarget_pinch", ...} line: the robot's thumb-to-finger tip gaps (mm)
where the human's are under 15 mm on the real motion (human gaps from the data's keypoints), on the
pinch gestures (``retarget.pinch.human_pinch``, 5 mm human gap, each finger) as tip-frame gaps and
as gaps between the two fingertips' collision geometry (``*_surface_gap_mm``, coal; negative:
penetration), the least gap the hand's kinematics allow for that pair (``reachable_mm``), the
fingertip error on open frames (human thumb > 40 mm from every fingertip: the pinch term is off
there), and ``colliding_frames``: frames where two fingers' URDF collision geometries (meshes as
convex hulls, coal's exact distance, every pair of geometries on different fingers) penetrate by
more than 1 mm. The one exception: the fingertip links of a thumb/finger pair the human is pinching
(within PINCH_CLOSE in the retargeter's own input) may touch, penetrating up to
CONTACT_TOLERANCE_MM (2 mm); deeper, they count as colliding. ``pinch_contact_frames`` counts the
frames such a contact penetrates by more than 1 mm, ``pinch_contact_max_mm`` the deepest.
Each with the pinch term and the collision
term on and off. And {"bench": "retarget_auto_scale"}: scale: auto on the
mirrored URDFs in ../shared.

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
BLOCK = 100  # frames per timing block
PASSES = 3  # times over the motion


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


class _Peer:
    """dex-retargeting in its own environment (benchmarks/_dex_peer.py), served block by block."""

    def __init__(self, robot: str, kp: np.ndarray) -> None:
        self.dir = tempfile.TemporaryDirectory()
        kp_path, self.out = Path(self.dir.name) / "kp.npy", Path(self.dir.name) / "out.npz"
        np.save(kp_path, kp)
        self.err = open(Path(self.dir.name) / "stderr.txt", "w+")  # noqa: SIM115 - read back on failure
        self.proc = subprocess.Popen([str(PEER_PY), str(Path(__file__).with_name("_dex_peer.py")),
                                      str(shared_path("data", "urdf")), robot, str(kp_path), str(self.out)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.err, text=True)
        line = self.proc.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(self._why())

    def _why(self) -> str:
        self.proc.kill()
        self.proc.wait()
        self.err.seek(0)
        err = self.err.read().strip()
        return f"peer failed: {err.splitlines()[-1] if err else self.proc.poll()}"

    def block(self, a: int, b: int) -> list[float]:
        self.proc.stdin.write(f"{a} {b}\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line.strip():
            raise RuntimeError(self._why())
        return [float(x) for x in line.split()]

    def finish(self, names: list[str]) -> np.ndarray:
        self.proc.stdin.write("\n")
        self.proc.stdin.flush()
        self.proc.wait(timeout=120)
        z = np.load(self.out)
        jn = [str(x) for x in z["joint_names"]]
        q = z["q"][:, [jn.index(n) for n in names]]  # the actuated joints, in our order
        self.err.close()
        self.dir.cleanup()
        return q


def _reachable(h, t: int, j: int) -> float:
    from scipy.optimize import minimize

    rng, best = np.random.default_rng(0), 1.0
    for _ in range(4):
        r = minimize(lambda q: np.linalg.norm(np.subtract(*h.fingertips(np.clip(q, h.lower, h.upper))[[t, j]])),
                     rng.uniform(h.lower, h.upper), method="L-BFGS-B", bounds=list(zip(h.lower, h.upper)))
        best = min(best, float(r.fun))
    return best


def _pinch_line(cfg_name: str, theta: np.ndarray, kp: np.ndarray) -> dict:
    from retarget.collision import CONTACT_TOLERANCE_MM, CollisionChecker
    from retarget.pinch import human_pinch, tip_gaps
    from retarget.retargeter import PINCH_CLOSE, human_tip_vectors

    path = REPO_ROOT / "configs" / "hands" / f"{cfg_name}.yaml"
    out = {"bench": "retarget_pinch", "hand": cfg_name}
    for label, pinch, coll in (("pinch_off", False, False), ("pinch_on", True, False), ("pinch_on_collision_on", True, True)):
        rt = Retargeter(path, refine=REFINE, cutoff_hz=0, pinch=pinch, collision=coll)
        h = rt.robot
        cc = CollisionChecker(h)
        t = h.human_fingers.index("thumb")
        gest, gest_surface = {}, {}
        for j, f in enumerate(h.human_fingers):
            if f != "thumb":
                th = human_pinch(f, 0.005)
                rt.q_raw = rt.targets.open_q.copy()
                for _ in range(3):
                    q, _ = rt.solve(th)
                    rt.q_raw = q
                gest[f] = round(tip_gaps(h.fingertips(q), h.human_fingers)[f] * 1000, 1)
                gest_surface[f] = round(cc.tip_gap_mm(q, t, j), 1)
        rt.q_raw = h.safe.copy()
        gaps, surf, open_err, ms = {}, {}, [], []
        colliding, contact_frames, contact_max, strict_max = 0, 0, 0.0, 0.0
        for th, k in zip(theta, kp):
            t0 = time.perf_counter()
            q, _ = rt.solve(th)
            ms.append((time.perf_counter() - t0) * 1000)
            rt.q_raw = q
            tips = h.fingertips(q)
            hd = {f: np.linalg.norm(k[4] - k[TIPS[f]]) for f in h.human_fingers if f != "thumb"}
            for j, f in enumerate(h.human_fingers):
                if f in hd and hd[f] < 0.015:
                    gaps.setdefault(f, []).append(tip_gaps(tips, h.human_fingers)[f] * 1000)
                    surf.setdefault(f, []).append(cc.tip_gap_mm(q, t, j))
            if min(hd.values()) > 0.04:
                open_err.append(_errors(rt, q[None], k[None])[0])
            # pinch contact: the fingertip links of a pair the human is pinching (the retargeter's own
            # input, within PINCH_CLOSE) may touch, up to CONTACT_TOLERANCE_MM deep
            v = human_tip_vectors(rt.human, th, h.human_fingers)
            contact = [(t, j) for j in range(len(v)) if j != t and np.linalg.norm(v[j] - v[t]) < PINCH_CLOSE]
            pen = cc.penetration(q, contact=contact)
            colliding += pen.depth_mm > 1.0
            strict_max = max(strict_max, pen.depth_mm)
            if pen.contact_mm > 1.0:
                contact_frames += 1
                contact_max = max(contact_max, pen.contact_mm)

        def _g(d):
            return {f: {"frames": len(g), "median": round(float(np.median(g)), 1), "max": round(float(np.max(g)), 1)}
                    for f, g in d.items()}

        out[label] = {"gesture_gap_mm": gest, "gesture_surface_gap_mm": gest_surface,
                      "motion_gap_mm": _g(gaps), "motion_surface_gap_mm": _g(surf),
                      "open_frames_fingertip_error_mm": round(float(np.mean(open_err)), 2),
                      "colliding_frames": int(colliding), "max_penetration_mm": round(strict_max, 2),
                      "pinch_contact_frames": int(contact_frames),
                      "pinch_contact_max_mm": round(contact_max, 2),
                      "pinch_contact_tolerance_mm": CONTACT_TOLERANCE_MM,
                      "ms_median": round(float(np.median(ms)), 4)}
    out["reachable_mm"] = {f: round(_reachable(h, t, j) * 1000, 1) for j, f in enumerate(h.human_fingers) if j != t}
    out["frames"] = len(theta)
    return out


def _auto_scale_line() -> dict:
    from retarget.calibration import calibrate
    from retarget.robot_hand import RobotHand, RobotHandConfig

    out = {"bench": "retarget_auto_scale"}
    for hand, cfg in (("allegro", "allegro"), ("inspire", "inspire")):
        sc = {}
        for side in ("right", "left"):
            p = REPO_ROOT / "configs" / "hands" / f"{cfg}_{side}.yaml"
            if not p.is_file():  # no shipped left Inspire config: the right one on the left URDF
                text = (REPO_ROOT / "configs" / "hands" / f"{cfg}_right.yaml").read_text().replace("_right.urdf", "_left.urdf")
                p = Path(tempfile.mkdtemp()) / f"{cfg}_left.yaml"
                p.write_text(text.replace("../../../shared", str(shared_path())))
            c = calibrate(RobotHand(RobotHandConfig.load(p)))
            sc[side] = {"scale_auto": round(c.scale, 4), "side_found": c.side}
        sc["ratio"] = round(sc["left"]["scale_auto"] / sc["right"]["scale_auto"], 4)
        out[hand] = sc
    return out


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
        peer, why = None, ""
        if not PEER_PY.exists():
            why = "no .venv-bench (make bench-env)"
        else:
            try:
                peer = _Peer(robot, kp)
            except (RuntimeError, OSError) as e:
                why = str(e)
        ours_q, ours_ms, peer_ms, lin_us, ratios = [], [], [], [], []
        rt.solve(theta[0])
        n, k = len(theta), 0
        for rep in range(PASSES):  # blocks of frames, ours and the peer's in turn (the order alternating)
            rt.q_raw = rt.robot.safe.copy()
            for a in range(0, n, BLOCK):
                b = min(a + BLOCK, n)
                ms_o, ms_p = [], None
                for who in (("ours", "peer") if k % 2 == 0 else ("peer", "ours")):
                    if who == "peer":
                        ms_p = peer.block(a, b) if peer is not None else None
                        continue
                    for th in theta[a:b]:
                        t = time.perf_counter()
                        q, _ = rt.solve(th)
                        ms_o.append((time.perf_counter() - t) * 1000)
                        rt.q_raw = q  # warm start, as the stateful wrapper does
                        if rep == 0:
                            ours_q.append(q)
                k += 1
                ours_ms += ms_o
                if ms_p is not None:
                    peer_ms += ms_p
                    ratios.append(float(np.median(ms_p) / np.median(ms_o)))
        for th in theta:
            alpha = lin.basis.to_alpha(th)
            t = time.perf_counter()
            lin.solve(th, alpha)
            lin_us.append((time.perf_counter() - t) * 1e6)
        ours_q = np.array(ours_q)
        e_pos, e_dir = _errors(rt, ours_q, kp)
        peer_q = peer.finish(rt.robot.actuated) if peer is not None else None
        line = {"bench": "retarget", "hand": cfg_name, "frames": len(theta), "ours_ms": _stats(ours_ms),
                "dex_retargeting_ms": _stats(peer_ms) if peer_q is not None else None,
                "speedup": round(float(np.median(ratios)), 2) if ratios else None,
                "speedup_range": [round(min(ratios), 2), round(max(ratios), 2)] if ratios else None,
                "timing": {"blocks": len(ratios), "frames_per_block": BLOCK, "passes": PASSES,
                           "speedup": "median over blocks of (peer's median ms / ours), the two run in turn"},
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
        print(json.dumps(_pinch_line(cfg_name, theta, kp)))
    print(json.dumps(_auto_scale_line()))


if __name__ == "__main__":
    main()
