"""The robot hand for Foxglove's 3D panel: its URDF (``/robot_description``) and its links' poses in
each commanded posture (``/robot/transforms``, foxglove.FrameTransforms), beside the human hand.

Frames (docs/foxglove.md):

- ``camera`` → ``robot_hand``: the human palm's pose (the tracker's bone 1), shifted by ``offset``
  (metres, camera frame; default 0.25 m to the right in the image), so that the robot hand moves
  with the human one, beside it. Before the first tracked frame, and while the hand is lost, it stays
  where it was last (at first: ``offset`` in front of the camera).
- ``robot_hand`` → the URDF's root link: the robot's palm turned onto the human palm's axes (the
  retargeter's own map of human axes into the robot palm, ``TargetMap.R``), so distal is distal and
  radial is radial on both hands.
- ``world`` → ``camera``: a z-up frame for the 3D panel's orbit camera (x forward from the lens,
  y left, z up: the camera's optical frame turned as ROS's ``camera_link``), constant.
- one transform per URDF joint, parent link → child link, as ROS's robot_state_publisher writes
  them, with the link names of the URDF: Foxglove's URDF renderer draws each link in the frame of
  its name, and its own joint transforms (at q = 0) are overridden by these.

Cost per frame (benchmarks/recorder.py, ``robot_transforms``): one Pinocchio forward kinematics, a
batched numpy inverse and product over the moving joints' links, the quaternions (compiled) and a
direct protobuf encoding; the fixed joints' transforms are encoded once.
"""
from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from retarget.robot_hand import RobotHand, RobotHandConfig, resolve_mesh
from tracker.model.rotations import quats_from_matrices

from .mcap_schema import (CAMERA_FRAME, RobotDescription, transform_entry, transform_prefix, transform_stamp,
                          transform_tail, transforms_payload)
from .messages import InvalidMessage, JointCommand, decode

log = logging.getLogger(__name__)

ROBOT_FRAME = "robot_hand"
WORLD_FRAME = "world"
#: world (x forward, y left, z up) → camera (OpenCV optical: x right, y down, z forward)
WORLD_TO_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
DEFAULT_OFFSET_M = (0.25, 0.0, 0.0)
#: where ``robot_hand`` lies before any human palm pose is known (camera frame, metres)
DEFAULT_PLACEMENT_M = (0.25, 0.0, 0.5)


def urdf_joints(urdf: Path) -> list[tuple[str, str, str, str]]:
    """(joint name, type, parent link, child link) of every URDF joint, in file order."""
    root = ET.parse(urdf).getroot()
    out = []
    for j in root.iter("joint"):
        p, c = j.find("parent"), j.find("child")
        if p is not None and c is not None:
            out.append((j.get("name", ""), j.get("type", "fixed"), p.get("link", ""), c.get("link", "")))
    return out


def description_urdf(config: RobotHandConfig) -> str:
    """The URDF text for ``/robot_description``: mesh file names that resolve under the config's
    ``package_dir`` become absolute ``file://`` URIs (a URDF read from a topic has no folder that
    relative names could be resolved against; Foxglove's desktop app loads ``file://`` meshes)."""
    tree = ET.parse(config.urdf)
    for m in tree.getroot().iter("mesh"):
        fn = m.get("filename", "")
        path = resolve_mesh(fn, config.package_dir, config.urdf)
        if path is not None:
            m.set("filename", path.as_uri())
    return ET.tostring(tree.getroot(), encoding="unicode")


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _right_handed(R: np.ndarray) -> np.ndarray:
    """Palm axes that form a rotation: a mirrored frame (det -1) gets its third axis as the cross
    product of the first two (the tracker's left-hand frames are rotations already: a guard)."""
    if np.linalg.det(R) < 0:
        R = R.copy()
        R[:, 2] = np.cross(R[:, 0], R[:, 1])
    return R


def palm_axes(robot: RobotHand) -> np.ndarray:
    """(3, 3): the human palm's axes (distal, radial, dorsal) as columns in the robot palm frame, the
    retargeter's own map (``TargetMap.R``)."""
    from retarget.retargeter import TargetMap
    from tracker.model.hand_model import HandModel

    return _right_handed(np.asarray(TargetMap(robot, HandModel()).R, dtype=float))


class RobotTransforms:
    """Encodes a robot hand's ``/robot/transforms`` per posture; see the module docstring.

    ``robot``: a RobotHand (its model is shared, never its data: this object has its own, so it may
    run on the recorder's thread while the retargeter runs on the pipeline's), a RobotHandConfig or a
    hand config path. ``axes``: the human palm's axes in the robot palm frame (default ``palm_axes``)."""

    def __init__(self, robot, offset=DEFAULT_OFFSET_M, axes: np.ndarray | None = None) -> None:
        import pinocchio as pin

        if not isinstance(robot, RobotHand):
            robot = RobotHand(robot if isinstance(robot, RobotHandConfig) else RobotHandConfig.load(robot))
        self.pin = pin
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.offset = np.asarray(offset, dtype=float)
        m = self.model
        joints = urdf_joints(robot.config.urdf)
        links = {lk for _, _, p, c in joints for lk in (p, c)}
        fid = {lk: m.getFrameId(lk, pin.BODY) for lk in links if m.existFrame(lk, pin.BODY)}
        children = {c for _, _, _, c in joints}
        roots = sorted(lk for lk in fid if lk not in children)
        self.root_link = roots[0] if roots else m.frames[1].name
        if self.root_link not in fid:
            fid[self.root_link] = m.getFrameId(self.root_link)
        q0 = robot.full(robot.clamp(np.zeros(robot.n)))
        pin.framesForwardKinematics(m, self.data, q0)
        moving, fixed_tails = [], []
        for name, jtype, p, c in joints:
            if p not in fid or c not in fid:
                log.warning("%s: joint %s (%s → %s) has no Pinocchio frames: not published", robot.name, name, p, c)
                continue
            if jtype == "fixed":  # constant: encoded once
                T = _rigid_inverse(self.data.oMf[fid[p]].homogeneous) @ self.data.oMf[fid[c]].homogeneous
                (qw, qx, qy, qz), = quats_from_matrices(T[None, :3, :3])
                fixed_tails.append((transform_prefix(p, c), transform_tail(*T[:3, 3], qw, qx, qy, qz)))
            else:
                moving.append((p, c))
        self.link_names = sorted({lk for pc in moving for lk in pc})  # each link's pose read once a frame
        self._frame_ids = [fid[x] for x in self.link_names]
        row = {lk: i for i, lk in enumerate(self.link_names)}
        self._parent_rows = np.array([row[p] for p, _ in moving], dtype=np.intp)
        self._child_rows = np.array([row[c] for _, c in moving], dtype=np.intp)
        self._prefixes = [transform_prefix(p, c) for p, c in moving]
        (qw, qx, qy, qz), = quats_from_matrices(WORLD_TO_CAMERA[None])
        self._fixed = [(transform_prefix(WORLD_FRAME, CAMERA_FRAME), transform_tail(0.0, 0.0, 0.0, qw, qx, qy, qz))]
        self._fixed += fixed_tails
        self._placement_prefix = transform_prefix(CAMERA_FRAME, ROBOT_FRAME)
        self._root_prefix = transform_prefix(ROBOT_FRAME, self.root_link)
        self._all_prefixes = [self._placement_prefix, self._root_prefix] + self._prefixes  # per frame, built once
        R = palm_axes(robot) if axes is None else np.asarray(axes, dtype=float)
        self._align = np.eye(4)
        self._align[:3, :3] = R.T  # robot palm coordinates → the human palm's axes
        self._placement = np.eye(4)
        self._placement[:3, 3] = DEFAULT_PLACEMENT_M
        self._names: tuple | None = None
        self._index = {j: i for i, j in enumerate(robot.actuated)}
        self.description = RobotDescription(data=description_urdf(robot.config), name=robot.name).SerializeToString()

    @property
    def transforms_per_message(self) -> int:
        return 2 + len(self._prefixes) + len(self._fixed)

    def q_from_command(self, payload: bytes) -> np.ndarray | None:
        """The actuated joint positions of a serialized teleop.JointCommand (None: not this hand's
        joints, or not a command)."""
        try:
            js = decode(JointCommand, payload).joints.joints
        except InvalidMessage:
            return None
        names = tuple(j.name for j in js)
        pos = [j.position for j in js]
        if names == self._names:
            return np.asarray(pos)
        if set(names) != set(self._index):
            return None
        if names == tuple(self.robot.actuated):
            self._names = names
            return np.asarray(pos)
        q = np.empty(len(self._index))
        for n, p in zip(names, pos):
            q[self._index[n]] = p
        return q

    def placement(self, human_palm: np.ndarray | None) -> np.ndarray:
        """``camera`` → ``robot_hand`` (4, 4): the human palm (camera frame) shifted by ``offset``;
        None: where it was last."""
        if human_palm is not None and np.all(np.isfinite(human_palm)):
            P = np.eye(4)
            P[:3, :3] = _right_handed(human_palm[:3, :3])
            P[:3, 3] = human_palm[:3, 3] + self.offset
            self._placement = P
        return self._placement

    def link_poses(self, q: np.ndarray) -> np.ndarray:
        """(L, 4, 4) world poses of ``link_names`` at actuated ``q`` (Pinocchio, this object's data)."""
        self.pin.framesForwardKinematics(self.model, self.data, self.robot.full(np.asarray(q, dtype=float)))
        oMf = self.data.oMf
        return np.array([oMf[i].homogeneous for i in self._frame_ids])

    def encode(self, q: np.ndarray, t_ns: int, human_palm: np.ndarray | None = None) -> bytes:
        """A serialized foxglove.FrameTransforms: the placement, the root alignment and one
        transform per URDF joint, stamped ``t_ns``."""
        M = self.link_poses(q)
        palm = self.data.oMf[self.robot.palm_id].homogeneous
        Mp, Mc = M[self._parent_rows], M[self._child_rows]
        Rp_t = Mp[:, :3, :3].transpose(0, 2, 1)
        R = Rp_t @ Mc[:, :3, :3]
        t = np.einsum("nij,nj->ni", Rp_t, Mc[:, :3, 3] - Mp[:, :3, 3])
        root = self._align @ _rigid_inverse(palm)  # robot_hand → root link
        place = self.placement(human_palm)
        head = np.stack([place, root])
        trans = np.concatenate([head[:, :3, 3], t])
        quats = quats_from_matrices(np.concatenate([head[:, :3, :3], R]))
        stamp = transform_stamp(t_ns)
        extra = b"".join(transform_entry(stamp, p, tail) for p, tail in self._fixed)
        return transforms_payload(self._all_prefixes, trans, quats, t_ns, extra)
