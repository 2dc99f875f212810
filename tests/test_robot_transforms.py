"""The robot hand in recordings for Foxglove: ``/robot_description`` once per file, and
``/robot/transforms`` per commanded posture, read back with the ``mcap`` reader and checked against
an independent Pinocchio forward kinematics; the shipped Foxglove layout."""
from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from teleop.messages import JointCommand, joint_states
from teleop.recorder import Recorder, RecorderConfig
from teleop.robot_transforms import DEFAULT_OFFSET_M, ROBOT_FRAME, WORLD_FRAME, WORLD_TO_CAMERA, RobotTransforms
from tracker.camera import Intrinsics
from tracker.frame import Frame
from tracker.hand_state import HandState
from tracker.model.hand_model import HandModel
from tracker.model.postures import GESTURES
from tracker.model.rotations import quat_to_matrix
from tracker.paths import REPO_ROOT, shared_path

HANDS = REPO_ROOT / "configs" / "hands"


def _hands():
    out = [HANDS / "default.yaml"]
    if shared_path("data", "urdf").is_dir():
        out += [HANDS / "allegro_right.yaml", HANDS / "inspire_right.yaml", HANDS / "shadow_right.yaml"]
    return out


def _record(path, config, n=6, seed=0, side="right"):
    """n frames with hand states and commands of random robot postures, through the Recorder with
    only the ``robot_hand`` metadata naming the hand; returns what went in."""
    import pinocchio as pin

    from retarget.robot_hand import RobotHandConfig

    cfg = RobotHandConfig.load(config)
    model = pin.buildModelFromUrdf(str(cfg.urdf))
    rng = np.random.default_rng(seed)
    intr = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    human = HandModel(side=side)
    rec = Recorder(path, RecorderConfig(images=False), {"robot_hand": {"config": str(config)}})
    rt = rec.robot_transforms
    assert rt is not None
    sent = []
    for i in range(n):
        q = rt.robot.lower + rng.random(rt.robot.n) * (rt.robot.upper - rt.robot.lower)
        order = rng.permutation(rt.robot.n) if i % 2 else np.arange(rt.robot.n)  # any joint order
        cmd = JointCommand(seq=i, hand=rt.robot.name)
        cmd.joints.CopyFrom(joint_states([rt.robot.actuated[k] for k in order], q[order], 0))
        theta = np.concatenate([[0.02 * i, -0.01, 0.5, 0.2, -0.3, 0.1 * i], GESTURES["pinch"]])
        status = "lost" if i == n - 1 else "tracking"
        hs = HandState(i, 1000 + i, status, human.keypoints(theta), theta)
        fr = Frame(i, np.zeros((48, 64), np.float32), intr, t_ns=1_000_000_000 + i * 33_333_333)
        rec.frame(fr, hs, cmd.SerializeToString(), None, None, human)
        sent.append((q, human.forward(theta).frames[1], status))
    rec.close()
    return cfg, model, sent


def _read(path):
    from mcap.reader import make_reader

    out = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((schema.name, message))
    return out


def _tree(msg):
    T, parent = {}, {}
    for tf in msg.transforms:
        M = np.eye(4)
        r = tf.rotation
        M[:3, :3] = quat_to_matrix([r.w, r.x, r.y, r.z])
        M[:3, 3] = [tf.translation.x, tf.translation.y, tf.translation.z]
        assert tf.child_frame_id not in T, f"{tf.child_frame_id} has two parents"
        T[tf.child_frame_id], parent[tf.child_frame_id] = M, tf.parent_frame_id
    return T, parent


def _chain(T, parent, frame, stop):
    M = np.eye(4)
    while frame != stop:
        M = T[frame] @ M
        frame = parent[frame]
    return M


@pytest.mark.parametrize("config", _hands(), ids=lambda p: p.stem)
def test_recorded_robot_transforms_match_pinocchio(tmp_path, config):
    import pinocchio as pin
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    from teleop.mcap_schema import RobotDescription

    cfg, model, sent = _record(tmp_path / "r.mcap", config)
    got = _read(tmp_path / "r.mcap")
    # the URDF once, as Foxglove's 3D panel reads it: a ``data`` string on /robot_description
    (schema, desc), = got["/robot_description"]
    urdf = ET.fromstring(RobotDescription.FromString(desc.data).data)
    links = {lk.get("name") for lk in urdf.iter("link")}
    assert links == {lk.get("name") for lk in ET.parse(cfg.urdf).getroot().iter("link")}
    tfs = got["/robot/transforms"]
    assert len(tfs) == len(sent) and {s for s, _ in tfs} == {"foxglove.FrameTransforms"}
    data = model.createData()
    palm_id = model.getFrameId(cfg.palm_frame)
    last_palm = None
    for (_, m), (q, human_palm, status) in zip(tfs, sent):
        msg = FrameTransforms.FromString(m.data)
        T, parent = _tree(msg)
        rt = RobotTransforms(cfg)
        pin.framesForwardKinematics(model, data, rt.robot.full(q))
        root = rt.root_link
        for link in links:  # every link, through the recorded URDF tree, where Pinocchio puts it
            want = data.oMf[model.getFrameId(link, pin.BODY)].homogeneous
            np.testing.assert_allclose(_chain(T, parent, link, root), want, atol=1e-9, err_msg=link)
        # beside the human hand: the robot palm at the human palm plus the offset, axes on axes
        place = T[ROBOT_FRAME]
        if status != "lost":
            last_palm = human_palm
        np.testing.assert_allclose(place[:3, 3], last_palm[:3, 3] + DEFAULT_OFFSET_M, atol=1e-9)
        palm_cam = _chain(T, parent, root, "camera") @ data.oMf[palm_id].homogeneous
        np.testing.assert_allclose(palm_cam[:3, 3], place[:3, 3], atol=1e-9)
        axes = rt._align[:3, :3].T  # the human axes in the robot palm frame
        np.testing.assert_allclose(palm_cam[:3, :3] @ axes[:, 0], human_palm[:3, 0] if status != "lost"
                                   else last_palm[:3, 0], atol=1e-9)
        np.testing.assert_allclose(T["camera"][:3, :3], WORLD_TO_CAMERA, atol=1e-12)
        assert parent["camera"] == WORLD_FRAME


def test_stamps_and_left_hand_placement(tmp_path):
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    cfg, model, sent = _record(tmp_path / "l.mcap", HANDS / "default.yaml", n=3, side="left")
    tfs = _read(tmp_path / "l.mcap")["/robot/transforms"]
    palm = None
    for i, ((_, m), (q, human_palm, status)) in enumerate(zip(tfs, sent)):
        palm = human_palm if status != "lost" else palm  # a lost hand: the robot stays where it was
        msg = FrameTransforms.FromString(m.data)
        stamps = {tf.timestamp.seconds * 10**9 + tf.timestamp.nanos for tf in msg.transforms}
        assert stamps == {1_000_000_000 + i * 33_333_333}  # the frame's capture time, every transform
        T, _ = _tree(msg)
        R = T[ROBOT_FRAME][:3, :3]
        assert np.linalg.det(R) > 0  # a rotation, as Foxglove needs
        np.testing.assert_allclose(R[:, :2], palm[:3, :2], atol=1e-9)  # the left palm's own first two axes


def test_hand_without_meshes_and_mesh_uris(tmp_path):
    bare = re.sub(r"(?s)<(visual|collision)>.*?</\1>", "",
                  (HANDS / "default_hand" / "default_hand.urdf").read_text())
    (tmp_path / "hand.urdf").write_text(bare)
    text = re.sub(r"(?m)^urdf:.*$", "urdf: hand.urdf", (HANDS / "default.yaml").read_text())
    (tmp_path / "hand.yaml").write_text(text)
    cfg, model, sent = _record(tmp_path / "b.mcap", tmp_path / "hand.yaml", n=2)
    assert len(_read(tmp_path / "b.mcap")["/robot/transforms"]) == 2
    if shared_path("data", "urdf").is_dir():
        from teleop.mcap_schema import RobotDescription

        desc = RobotDescription.FromString(RobotTransforms(HANDS / "allegro_right.yaml").description).data
        names = [m.get("filename") for m in ET.fromstring(desc).iter("mesh")]
        assert names and all(n.startswith("file:///") for n in names)
        from pathlib import Path
        from urllib.parse import unquote, urlparse

        assert all(Path(unquote(urlparse(n).path)).is_file() for n in names)


def test_commands_of_another_hand_give_no_robot_transforms(tmp_path):
    rt = RobotTransforms(HANDS / "default.yaml")
    cmd = JointCommand(hand="other")
    cmd.joints.CopyFrom(joint_states([f"j{i}" for i in range(rt.robot.n)], [0.1] * rt.robot.n, 0))
    assert rt.q_from_command(cmd.SerializeToString()) is None
    assert rt.q_from_command(b"\xff\xff garbage") is None
    rec = Recorder(tmp_path / "o.mcap", RecorderConfig(images=False), robot=rt)
    intr = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    rec.frame(Frame(0, np.zeros((48, 64), np.float32), intr), None, cmd.SerializeToString())
    rec.close()
    got = _read(tmp_path / "o.mcap")
    assert "/robot/transforms" not in got and len(got["/robot_description"]) == 1 and len(got["/robot/command"]) == 1
    rec = Recorder(tmp_path / "n.mcap", RecorderConfig(images=False), {"robot_hand": {"config": "x"}}, robot=False)
    rec.close()
    assert "/robot_description" not in _read(tmp_path / "n.mcap")


def test_shipped_foxglove_layout_is_the_generated_one():
    from teleop.foxglove_layout import LAYOUT_PATH, layout

    shipped = json.loads(LAYOUT_PATH.read_text())
    assert shipped == layout(), "configs/foxglove/teleop.json is stale: run python -m teleop.foxglove_layout"
    text = json.dumps(shipped)
    assert '"/robot_description"' in text and '"panelType": "ThreeDee"' in text and '"world"' in text
