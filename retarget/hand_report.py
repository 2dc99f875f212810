"""What a robot hand config holds, for a person checking it (``teleop hands list`` / ``check``):
joints, limits, fingertips, mimic joints, meshes, the robot synergy basis and the mapping's error."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tracker.errors import InputError

from retarget.calibration import axes_warnings
from retarget.retargeter import Retargeter
from retarget.robot_hand import RobotHand, RobotHandConfig, mesh_files

UNREACHED_MM = 25.0  # a finger whose synergy-map fingertip error over the corpus exceeds this, and
UNREACHED_RATIO = 2.0  # this many times the other fingers' median, is reported ...
REACH_SHARE = 0.7  # ... as the hand's reach (a note) where the IK alone misses by this share of it
# with the finger at a joint limit, else as a warning (shipped: Inspire's thumb 41-44 mm, the IK 37-40
# mm at its limits: how far that thumb reaches, not a config error)


def list_hands(hands_dir: Path, relative_to: Path | None = None) -> list[dict]:
    """One row per ``*.yaml`` in ``hands_dir``: name and joint counts, or the error that stops it loading."""
    rows = []
    for p in sorted(Path(hands_dir).glob("*.yaml")):
        name = str(p.relative_to(relative_to)) if relative_to else str(p)
        try:
            cfg = RobotHandConfig.load(p)
            h = RobotHand(cfg)
            rows.append({"config": name, "name": cfg.name, "joints": len(h.joint_names), "actuated": h.n,
                         "mimic": len(h.mimic), "fingers": h.finger_names, "ok": True})
        except InputError as e:
            rows.append({"config": name, "ok": False, "error": str(e)})
    return rows


def check_hand(config: str | Path, cache: bool = True) -> dict:
    """The hand's model and mapping as ``teleop hands check`` reports them."""
    rt = Retargeter(config, method="synergy", cache=cache)
    h = rt.robot
    meshes = mesh_files(h.config)
    cal = rt.targets.calibration
    warnings = axes_warnings(cal, h.config.hand_axes, h.config.scale, str(config))
    # with the axes or the scale in doubt, a finger far from its targets is not put down to the hand's reach
    doubt = bool(warnings)
    missing = sorted({(m.link, m.kind, m.filename) for m in meshes if m.path is None})
    for link, kind, fn in missing:
        warnings.append(f"{config}: link {link}: {kind} mesh {fn} not found under package_dir {h.config.package_dir}"
                        + (": that link is drawn with its collision geometry" if kind == "visual" else ""))
    geo_side = cal.side
    cfg_side = "right" if rt.targets.handedness > 0 else "left"
    if h.config.hand_axes is not None and cfg_side != geo_side:
        warnings.append(f"{config}: hand_axes make this a {cfg_side} hand but the fingers' geometry is a {geo_side} "
                        f"hand (the thumb's side, the way the fingers curl): check hand_axes.radial (the geometry "
                        f"gives {np.round(cal.radial, 3).tolist()}) or set hand_axes: auto")
        doubt = True
    notes = []
    err = np.asarray(rt.map.finger_error_mm, float)
    ik_err = at_limit = None
    for i, (f, e) in enumerate(zip(h.finger_names, err)):
        others = np.delete(err, i)
        if e <= UNREACHED_MM or (len(others) and e <= UNREACHED_RATIO * float(np.median(others))):
            continue
        if ik_err is None:
            ik_err, at_limit = _reach(rt)
        if not doubt and ik_err[i] >= REACH_SHARE * e and at_limit[i] >= 0.5:
            notes.append(f"fingers.{f}: {e:.0f} mm from its targets on average over the posture corpus (the IK "
                         f"alone {ik_err[i]:.0f} mm, at a joint limit in {at_limit[i]:.0%} of the postures): the "
                         f"hand's reach")
        else:
            warnings.append(f"{config}: fingers.{f} misses its targets by {e:.0f} mm on average over the posture "
                            f"corpus ({UNREACHED_RATIO:g}x the other fingers' or more; the IK alone {ik_err[i]:.0f} mm): "
                            f"check fingers.{f}.tip_frame and .human, and the scale ({rt.targets.scale:.2f}; the "
                            f"fingers' lengths give {cal.scale:.2f})")
    return {"config": str(config), "name": h.name, "urdf": str(h.config.urdf), "joints": h.joint_names,
            "actuated": h.actuated,
            "mimic": {j: {"joint": s, "multiplier": m, "offset": o} for j, (s, m, o) in h.mimic.items()},
            "limits": {j: [round(float(lo), 4), round(float(hi), 4)] for j, lo, hi in zip(h.actuated, h.lower, h.upper)},
            "fingers": {f: {"tip_frame": h.config.fingers[f][0], "human": h.config.fingers[f][1]}
                        for f in h.finger_names},
            "meshes": {"package_dir": str(h.config.package_dir), "found": sum(m.path is not None for m in meshes),
                       "missing": sorted({m.filename for m in meshes if m.path is None})},
            "scale": round(rt.targets.scale, 4), "scale_from_finger_lengths": round(cal.scale, 4),
            "side": geo_side, "side_from_hand_axes": cfg_side,
            "axes_from_geometry": {k: [round(float(x), 3) for x in v] for k, v in
                                   (("distal", cal.distal), ("radial", cal.radial), ("dorsal", cal.dorsal))},
            "open_posture": {j: round(float(v), 3) for j, v in zip(h.actuated, cal.open_q)},
            "synergy_map_fingertip_error_mm_per_finger": {f: round(float(e), 1) for f, e in
                                                          zip(h.finger_names, rt.map.finger_error_mm)},
            "warnings": warnings, "notes": notes,
            "robot_synergies_explained_variance": [round(float(x), 4) for x in rt.map.explained_variance[:6]],
            "synergy_map_fingertip_error_mm": round(rt.map.fingertip_error_mm, 2),
            "filter_lag_ms": round(rt.lag_ms, 1)}


def _reach(rt: Retargeter, step: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Per finger over every ``step``-th corpus posture: the IK's own fingertip error (mm; what the
    hand can reach at all) and the share of postures with one of the finger's joints at a limit."""
    from tracker.model.hand_model import N_POSE
    from tracker.model.posture_corpus import grasp_corpus

    from retarget.collision import joint_fingers
    from retarget.retargeter import human_tip_vectors, ik_solve

    h = rt.robot
    jf = joint_fingers(h)
    fingers_of = np.full(h.n, -1)
    for j, f in jf.items():
        name = h.model.names[j]
        if name in h.actuated:
            fingers_of[h.actuated.index(name)] = f
    q, theta = rt.targets.open_q.copy(), np.zeros(N_POSE + 22)
    err, lim = [], []
    for post in grasp_corpus()[::step]:
        theta[N_POSE:] = post
        t = rt.targets.targets(human_tip_vectors(rt.human, theta, h.human_fingers))
        q = ik_solve(h, t, q, iterations=25)
        err.append(np.linalg.norm(h.fingertips(q) - t, axis=1) * 1000)
        at = (q <= h.lower + 1e-3) | (q >= h.upper - 1e-3)
        lim.append([bool(at[fingers_of == f].any()) for f in range(len(h.finger_names))])
    return np.mean(err, axis=0), np.mean(lim, axis=0)
