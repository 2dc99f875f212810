"""What a robot hand config holds, for a person checking it (``teleop hands list`` / ``check``):
joints, limits, fingertips, mimic joints, meshes, the robot synergy basis and the mapping's error."""
from __future__ import annotations

from pathlib import Path

from tracker.errors import InputError

from retarget.calibration import axes_warnings
from retarget.retargeter import Retargeter
from retarget.robot_hand import RobotHand, RobotHandConfig, mesh_files

UNREACHED_MM = 25.0  # a finger whose synergy-map fingertip error over the corpus exceeds this is reported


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
    for f, e in zip(h.finger_names, rt.map.finger_error_mm):
        if e > UNREACHED_MM:
            warnings.append(f"{config}: fingers.{f} misses its targets by {e:.0f} mm on average over the posture "
                            f"corpus: check fingers.{f}.tip_frame and .human, and the scale "
                            f"({rt.targets.scale:.2f}; the fingers' lengths give {cal.scale:.2f})")
    return {"config": str(config), "name": h.name, "urdf": str(h.config.urdf), "joints": h.joint_names,
            "actuated": h.actuated,
            "mimic": {j: {"joint": s, "multiplier": m, "offset": o} for j, (s, m, o) in h.mimic.items()},
            "limits": {j: [round(float(lo), 4), round(float(hi), 4)] for j, lo, hi in zip(h.actuated, h.lower, h.upper)},
            "fingers": {f: {"tip_frame": h.config.fingers[f][0], "human": h.config.fingers[f][1]}
                        for f in h.finger_names},
            "meshes": {"package_dir": str(h.config.package_dir), "found": sum(m.path is not None for m in meshes),
                       "missing": sorted({m.filename for m in meshes if m.path is None})},
            "scale": round(rt.targets.scale, 4), "scale_from_finger_lengths": round(cal.scale, 4),
            "side": "right" if rt.targets.handedness > 0 else "left",
            "axes_from_geometry": {k: [round(float(x), 3) for x in v] for k, v in
                                   (("distal", cal.distal), ("radial", cal.radial), ("dorsal", cal.dorsal))},
            "open_posture": {j: round(float(v), 3) for j, v in zip(h.actuated, cal.open_q)},
            "synergy_map_fingertip_error_mm_per_finger": {f: round(float(e), 1) for f, e in
                                                          zip(h.finger_names, rt.map.finger_error_mm)},
            "warnings": warnings,
            "robot_synergies_explained_variance": [round(float(x), 4) for x in rt.map.explained_variance[:6]],
            "synergy_map_fingertip_error_mm": round(rt.map.fingertip_error_mm, 2),
            "filter_lag_ms": round(rt.lag_ms, 1)}
