"""`teleop replay` to a live Foxglove view re-sends the recording's robot URDF
(``/robot_description``, written once per file) every LIVE_DESCRIPTION_EVERY_S, as the live view
does, so that a client connecting mid-replay can draw the robot hand."""
import numpy as np

import teleop.recorder as recorder
from teleop.messages import JointCommand, joint_states
from teleop.recorder import Recorder, RecorderConfig
from teleop.replay import _play
from tracker.camera import Intrinsics
from tracker.frame import Frame
from tracker.hand_state import HandState
from tracker.model.hand_model import HandModel
from tracker.model.postures import GESTURES
from tracker.paths import REPO_ROOT


class _Live:
    def __init__(self):
        self.sent = []

    def log(self, topic, payload, t_ns):
        self.sent.append((topic, payload))


def _record(path, n=5):
    intr = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    human = HandModel()
    rec = Recorder(path, RecorderConfig(images=False), {"robot_hand": {"config": str(REPO_ROOT / "configs" / "hands"
                                                                                    / "default.yaml")}})
    rt = rec.robot_transforms
    for i in range(n):
        cmd = JointCommand(seq=i, hand=rt.robot.name)
        cmd.joints.CopyFrom(joint_states(rt.robot.actuated, rt.robot.safe, 0))
        theta = np.concatenate([[0, 0, 0.5, 0, 0, 0], GESTURES["open"]])
        hs = HandState(i, 1000 + i, "tracking", human.keypoints(theta), theta)
        rec.frame(Frame(i, np.zeros((48, 64), np.float32), intr, t_ns=1_000_000_000 + i * 33_333_333), hs,
                  cmd.SerializeToString(), None, None, human)
    rec.close()


def test_replay_resends_the_urdf_to_the_live_view(tmp_path, monkeypatch):
    path = tmp_path / "r.mcap"
    _record(path)
    live = _Live()
    _play(path, 1000.0, live, None)
    topics = [t for t, _ in live.sent]
    assert topics.count("/robot_description") == 1  # the recorded one; a fast replay is over in < 2 s
    first = topics.index("/robot_description")
    urdf = live.sent[first][1]

    monkeypatch.setattr(recorder, "LIVE_DESCRIPTION_EVERY_S", 0.0)  # due again before every message
    live = _Live()
    _play(path, 1000.0, live, None)
    after = live.sent[first + 1:]
    others = [p for t, p in after if t != "/robot_description"]
    again = [p for t, p in after if t == "/robot_description"]
    assert len(others) > 5 and len(again) == len(others)
    assert all(p == urdf for p in again)
    assert [t for t, _ in live.sent[:first + 1]] == topics[:first + 1]  # nothing before the URDF is known
