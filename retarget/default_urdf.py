"""The project's own anthropomorphic robot hand (URDF with simple geometry), so the product runs on
a fresh clone. Five fingers, 20 revolute joints: per finger an abduction and three flexion joints
(the thumb: CMC abduction and flexion, MCP, IP). Frames: ``palm`` (x distal, y towards the thumb,
z out of the back of the hand, like the human hand model), ``<finger>_tip`` at each fingertip.

``write_default_urdf`` regenerates ``configs/hands/default_hand/default_hand.urdf``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

FINGER_SPECS = {
    # base xyz in the palm frame (m), splay about z (deg), segment lengths (m), radius (m)
    "thumb": ((0.025, 0.030, -0.012), 45.0, (0.046, 0.034, 0.028), 0.010),
    "index": ((0.095, 0.026, 0.0), 5.0, (0.046, 0.028, 0.024), 0.009),
    "middle": ((0.098, 0.004, 0.0), 0.0, (0.050, 0.032, 0.025), 0.009),
    "ring": ((0.093, -0.017, 0.0), -5.0, (0.047, 0.030, 0.024), 0.0085),
    "pinky": ((0.083, -0.036, 0.0), -10.0, (0.038, 0.023, 0.021), 0.008),
}
# joint limits (rad): abduction, flexion 1, 2, 3
LIMITS = {
    "thumb": ((-0.3, 1.2), (-0.3, 1.0), (-0.2, 1.1), (-0.2, 1.4)),
    "finger": ((-0.35, 0.35), (-0.3, 1.6), (0.0, 1.9), (0.0, 1.5)),
}


def _link(name: str, length: float, radius: float) -> str:
    # a cylinder along +x from the joint to the next one
    return f"""  <link name="{name}">
    <visual>
      <origin xyz="{length / 2:.5f} 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="{length:.5f}" radius="{radius:.5f}"/></geometry>
    </visual>
    <collision>
      <origin xyz="{length / 2:.5f} 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="{length:.5f}" radius="{radius:.5f}"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
"""


def _joint(name: str, parent: str, child: str, xyz, rpy, axis, limit) -> str:
    return f"""  <joint name="{name}" type="revolute">
    <parent link="{parent}"/>
    <child link="{child}"/>
    <origin xyz="{xyz[0]:.5f} {xyz[1]:.5f} {xyz[2]:.5f}" rpy="{rpy[0]:.6f} {rpy[1]:.6f} {rpy[2]:.6f}"/>
    <axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>
    <limit lower="{limit[0]:.4f}" upper="{limit[1]:.4f}" effort="2.0" velocity="6.0"/>
  </joint>
"""


def default_hand_urdf() -> str:
    parts = ['<?xml version="1.0"?>\n<robot name="synergy_default_hand">\n',
             """  <link name="palm">
    <visual><origin xyz="0.045 0 0" rpy="0 0 0"/><geometry><box size="0.095 0.085 0.025"/></geometry></visual>
    <collision><origin xyz="0.045 0 0" rpy="0 0 0"/><geometry><box size="0.095 0.085 0.025"/></geometry></collision>
    <inertial><mass value="0.3"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
  </link>
"""]
    for f, (base, splay, lengths, radius) in FINGER_SPECS.items():
        lim = LIMITS["thumb" if f == "thumb" else "finger"]
        # thumb: pitched towards the palm and rolled so that it flexes across the palm
        rpy = (-1.1, 0.45, np.radians(splay)) if f == "thumb" else (0.0, 0.0, np.radians(splay))
        names = ["abd", "flex1", "flex2", "flex3"]
        parts.append(_link(f"{f}_base", 0.001, radius))
        parts.append(_joint(f"{f}_abd", "palm", f"{f}_base", base, rpy, (0, 0, 1), lim[0]))
        parent = f"{f}_base"
        for k, L in enumerate(lengths):
            child = f"{f}_link{k + 1}"
            parts.append(_link(child, L, radius * (1.0 - 0.1 * k)))
            xyz = (0.0, 0.0, 0.0) if k == 0 else (lengths[k - 1], 0.0, 0.0)
            parts.append(_joint(f"{f}_{names[k + 1]}", parent, child, xyz, (0, 0, 0), (0, 1, 0), lim[k + 1]))
            parent = child
        parts.append(f'  <link name="{f}_tip"/>\n')
        parts.append(f"""  <joint name="{f}_tip_joint" type="fixed">
    <parent link="{parent}"/>
    <child link="{f}_tip"/>
    <origin xyz="{lengths[-1]:.5f} 0 0" rpy="0 0 0"/>
  </joint>
""")
    parts.append("</robot>\n")
    return "".join(parts)


def default_urdf_path() -> Path:
    return Path(__file__).resolve().parents[1] / "configs" / "hands" / "default_hand" / "default_hand.urdf"


def write_default_urdf(path: str | Path | None = None) -> Path:
    path = Path(path) if path else default_urdf_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(default_hand_urdf())
    return path
