"""What ``scale: auto`` and ``hand_axes: auto`` mean, computed from the URDF alone.

Nothing here trusts q = 0, the palm frame's orientation or the hand's side:

- the **open posture** is searched for: joint by joint (coordinate search over each joint's range,
  three sweeps), each finger is stretched to put its tip as far as it goes from its own first joint
  and from the palm frame's origin (a joint whose range moves the tip by less than 2 mm that way
  keeps the value nearest 0; a finger whose q = 0 is within 1.5% as stretched keeps q = 0); then,
  on finer grids, each non-thumb finger straight and pointing
  along the fingers' mean direction; sideways (abduction) joints of those fingers go back to the
  value nearest 0;
- **distal** is the mean direction from the palm frame's origin to the open non-thumb fingertips
  (the way the human's distal axis points from the wrist), which does not depend on how the palm
  frame's axes are turned; the open fingers' own directions (first joint → tip) steer the search
  for straight fingers;
- **radial** runs from the most ulnar to the most radial mapped non-thumb finger (by the human
  fingers they follow), or from the finger towards the thumb's base when only one finger is mapped;
- **dorsal** is the opposite of the way the fingertips move when the fingers curl (the palm side is
  where fingers flex to). Whether dorsal = distal × radial (a right hand) or its opposite (a left
  hand, the mirror image) is the hand's **handedness**; the human fingertip vectors (in the human
  palm's own distal/radial/dorsal axes, the same numbers for a left and a right human hand) are
  mapped with it, so a left robot hand gets the mirror image of what its right twin gets;
- **scale** is the median over the non-thumb fingers of (robot finger length, first joint → tip in
  the open posture) / (human finger length, knuckle → tip, in the open human hand model): mirror
  images have the same lengths, and the palm frame plays no part.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from tracker.model.hand_model import FINGERS, N_PARAMS, HandModel

from .robot_hand import RobotHand

log = logging.getLogger(__name__)

HUMAN_BASE = {"thumb": 1, "index": 5, "middle": 9, "ring": 13, "pinky": 17}
HUMAN_TIP = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "pinky": 20}
GRID = 9  # values tried per joint and sweep
MIN_GAIN = 0.002  # m: a joint moving the tip by less than this (the stretch measure) keeps its value
ZERO_KEEP = 0.985  # a finger at q = 0 this stretched (of the searched maximum) keeps q = 0


@dataclass
class HandCalibration:
    open_q: np.ndarray  # (n,) the open posture found
    open_tips: np.ndarray  # (F, 3) fingertips there, palm frame
    bases: np.ndarray  # (F, 3) each finger's first joint there
    distal: np.ndarray  # unit vectors in the palm frame, from the geometry
    radial: np.ndarray
    dorsal: np.ndarray
    handedness: int  # +1: dorsal = distal x radial (right hand); -1: a left (mirrored) hand
    finger_lengths: np.ndarray  # (F,) first joint -> tip, open (m)
    human_lengths: np.ndarray  # (F,) knuckle -> tip of the mapped human fingers (m)
    scale: float  # the automatic scale
    notes: list[str] = field(default_factory=list)

    @property
    def side(self) -> str:
        return "right" if self.handedness > 0 else "left"


def _stretch(robot: RobotHand, q: np.ndarray, fingers, distal: np.ndarray | None = None) -> float:
    """How stretched the fingers are: each tip's distance from its first joint plus, without
    ``distal``, from the palm frame's origin; with it, also its reach along ``distal``."""
    tips, bases = robot.fingertips_and_bases(q)
    if distal is None:
        return float(sum(np.linalg.norm(tips[f]) + np.linalg.norm(tips[f] - bases[f]) for f in fingers))
    return float(sum((tips[f] - bases[f]) @ distal + np.linalg.norm(tips[f] - bases[f]) + np.linalg.norm(tips[f])
                     for f in fingers))


def _joint_fingers(robot: RobotHand) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for f, cols in enumerate(robot.finger_joints):
        for a in cols:
            out.setdefault(int(a), []).append(f)
    return out


def _coordinate_search(robot: RobotHand, q: np.ndarray, sign: float, sweeps: int, distal=None,
                       min_gain: float = MIN_GAIN, span: float = 1.0) -> np.ndarray:
    """Each joint in turn to the grid value that maximises (sign +1) or minimises (-1) the stretch of
    the fingers it moves, if that changes it by more than ``min_gain``; the grid covers ``span`` of
    the joint's range around its value (1: the whole range)."""
    q = q.copy()
    for _ in range(sweeps):
        changed = False
        for a, fingers in _joint_fingers(robot).items():
            if distal is not None:
                fingers = [f for f in fingers if robot.human_fingers[f] != "thumb"]
                if not fingers:
                    continue
            best_v, best = q[a], sign * _stretch(robot, q, fingers, distal)
            half = 0.5 * span * (robot.upper[a] - robot.lower[a])
            lo, hi = (robot.lower[a], robot.upper[a]) if span >= 1 else (max(robot.lower[a], q[a] - half),
                                                                          min(robot.upper[a], q[a] + half))
            for v in np.linspace(lo, hi, GRID):
                trial = q.copy()
                trial[a] = v
                s = sign * _stretch(robot, trial, fingers, distal)
                if s > best + min_gain:
                    best_v, best = v, s
            if best_v != q[a]:
                q[a] = best_v
                changed = True
        if not changed:
            break
    return q


def open_posture(robot: RobotHand) -> np.ndarray:
    """The stretch search from q = 0; a finger whose q = 0 is (within ZERO_KEEP) as stretched as
    what the search found keeps q = 0: the URDF's own open finger, not a hyperextended one that the
    search prefers by a few millimetres (Allegro's thumb at its -0.19 rad limit: 0.7% more stretch
    and a tip 20 mm away, which shifted every target and cost 2.7 mm of fingertip error)."""
    zero = robot.clamp(np.zeros(robot.n))
    q = _coordinate_search(robot, zero, +1.0, 3)
    for f, cols in enumerate(robot.finger_joints):
        trial = q.copy()
        trial[cols] = zero[cols]
        if _stretch(robot, trial, [f]) >= ZERO_KEEP * _stretch(robot, q, [f]):
            q = trial
    return q


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else v


def joint_axes(robot: RobotHand, q: np.ndarray) -> np.ndarray:
    """(n, 3) each actuated joint's rotation axis in the palm frame (zero for a prismatic joint)."""
    pin = robot.pin
    pin.computeJointJacobians(robot.model, robot.data, robot.full(q))
    pin.updateFramePlacements(robot.model, robot.data)
    R = robot.data.oMf[robot.palm_id].rotation
    w = (R.T @ robot.data.J[3:]) @ robot.E  # angular rows; the chain rule through mimic joints
    return np.array([_unit(w[:, a]) for a in range(robot.n)])


def _axes(robot: RobotHand, tips, bases):
    hf = robot.human_fingers
    non_thumb = [i for i, h in enumerate(hf) if h != "thumb"]
    thumb = [i for i, h in enumerate(hf) if h == "thumb"]
    # the mean palm-origin → fingertip direction, as the human's distal axis is seen from the wrist
    # (the mean first joint → tip direction instead cost Inspire 1.5 mm of fingertip error: 5 deg)
    distal = _unit(np.mean(tips[non_thumb], axis=0))
    if len(non_thumb) >= 2:
        order = sorted(non_thumb, key=lambda i: FINGERS.index(hf[i]))
        radial = tips[order[0]] - tips[order[-1]]
    elif thumb:
        radial = bases[thumb[0]] - bases[non_thumb[0]]
    else:  # pragma: no cover - a config needs 2 fingers: with no thumb, 2 non-thumb fingers
        radial = np.cross([0.0, 0.0, 1.0], distal)
    return distal, _unit(radial - distal * (radial @ distal))


def calibrate(robot: RobotHand, human: HandModel | None = None) -> HandCalibration:
    human = human or HandModel()
    notes: list[str] = []
    q_open = open_posture(robot)
    tips, bases = robot.fingertips_and_bases(q_open)
    # then the non-thumb fingers straight and along their mean direction (coarse, then fine grids)
    nt = [i for i, h in enumerate(robot.human_fingers) if h != "thumb"]
    d0 = _unit(np.mean([_unit(tips[i] - bases[i]) for i in nt], axis=0))  # the fingers' own mean direction
    q_open = _coordinate_search(robot, q_open, +1.0, 2, d0, 1e-4)
    q_open = _coordinate_search(robot, q_open, +1.0, 2, d0, 1e-5, span=0.25)
    q_open = _coordinate_search(robot, q_open, +1.0, 1, d0, 1e-6, span=1 / 16)
    tips, bases = robot.fingertips_and_bases(q_open)
    # A non-thumb finger's sideways (abduction) joints, axes nearer the palm's normal than its
    # radial axis, go back to their value nearest 0: stretching fans the fingers out otherwise.
    distal, radial = _axes(robot, tips, bases)
    normal = np.cross(distal, radial)
    axes = joint_axes(robot, q_open)
    zero = robot.clamp(np.zeros(robot.n))
    for f, cols in enumerate(robot.finger_joints):
        if robot.human_fingers[f] != "thumb":
            for a in cols:
                if abs(axes[a] @ normal) > abs(axes[a] @ radial):
                    q_open[a] = zero[a]
    tips, bases = robot.fingertips_and_bases(q_open)
    hf = robot.human_fingers
    non_thumb = [i for i, h in enumerate(hf) if h != "thumb"]
    thumb = [i for i, h in enumerate(hf) if h == "thumb"]
    distal, radial = _axes(robot, tips, bases)
    # palmar: where the fingertips go when the fingers curl
    q_curl = _coordinate_search(robot, q_open, -1.0, 1)
    tips_curl = robot.fingertips(q_curl)
    palmar = (tips_curl[non_thumb] - tips[non_thumb]).mean(axis=0)
    palmar = palmar - distal * (palmar @ distal) - radial * (palmar @ radial)
    right = np.cross(distal, radial)
    if np.linalg.norm(palmar) < 1e-3:
        handedness = 1
        notes.append("the fingers do not curl to one side: the palm side is a guess (right hand); "
                     "set hand_axes with a dorsal vector")
    else:
        handedness = 1 if float(-palmar @ right) > 0 else -1
    dorsal = handedness * right
    if thumb and len(non_thumb) >= 2:
        side = (bases[thumb[0]] - bases[non_thumb].mean(axis=0)) @ radial
        if side < 0:
            notes.append("the thumb's base lies on the ulnar side of the mapped fingers: check which robot "
                         "finger follows which human finger (fingers.*.human)")
    pose = human.forward(np.zeros(N_PARAMS))
    kp = human.keypoints(pose)
    human_len = np.array([np.linalg.norm(kp[HUMAN_TIP[h]] - kp[HUMAN_BASE[h]]) for h in hf])
    lengths = np.linalg.norm(tips - bases, axis=1)
    scale = float(np.median(lengths[non_thumb] / human_len[non_thumb]))
    moved = np.abs(q_open - robot.clamp(np.zeros(robot.n))) > 0.2
    if moved.any():
        notes.append("q = 0 is not an open hand; the open posture used: "
                     + ", ".join(f"{robot.actuated[a]}={q_open[a]:.2f}" for a in np.nonzero(moved)[0]))
    return HandCalibration(q_open, tips, bases, distal, radial, dorsal, handedness, lengths, human_len, scale, notes)


def _angle_deg(a, b) -> float:
    a, b = _unit(np.asarray(a, float)), _unit(np.asarray(b, float))
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def axes_warnings(cal: HandCalibration, hand_axes: dict | None, scale: float | None, where: str) -> list[str]:
    """What a person should hear about a config's hand_axes and scale against the URDF's geometry."""
    out = list(cal.notes)
    if hand_axes is not None:
        for k, geo in (("distal", cal.distal), ("radial", cal.radial), ("dorsal", cal.dorsal)):
            if k in hand_axes:
                ang = _angle_deg(hand_axes[k], geo)
                if ang > 35.0:
                    out.append(f"{where}: hand_axes.{k} {list(hand_axes[k])} is {ang:.0f} deg from what the fingers' "
                               f"geometry gives ({np.round(geo, 3).tolist()}): set hand_axes: auto or "
                               f"{k}: {np.round(geo, 3).tolist()}")
    if scale is not None and not 0.7 < scale / cal.scale < 1.4:
        out.append(f"{where}: scale {scale:g} is far from the fingers' length ratio ({cal.scale:.2f}): "
                   f"set scale: auto, or check it")
    return out
