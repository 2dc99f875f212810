"""Only a ``tracking`` hand state moves the robot: a cold start's first fit (``init``) and a lost
frame leave the command where it was, in the live pipeline (``teleop retarget``'s file loop:
tests/test_retarget.py; the retracked replay uses the same ``drives_robot``)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from retarget.retargeter import Retargeter
from teleop import pipeline
from tracker.model.postures import GESTURES
from tracker.hand_state import drives_robot
from tracker.paths import REPO_ROOT

HAND = REPO_ROOT / "configs" / "hands" / "default.yaml"


def test_only_tracking_drives_the_robot():
    assert drives_robot("tracking")
    assert not drives_robot("init") and not drives_robot("lost") and not drives_robot(None)


def test_the_pipeline_holds_the_robot_until_the_hand_is_tracked():
    fist = np.concatenate([[0, 0, 0.6, 0, 0, 0], GESTURES["fist"]])  # global pose (6) + posture (22)
    statuses = ["lost", "init", "init", "tracking", "tracking", "lost", "tracking"]

    class Tracker:
        def __init__(self):
            self.k = 0

        def step(self, fr):
            st = statuses[self.k]
            self.k += 1
            return SimpleNamespace(status=st, theta=None if st == "lost" else fist, alpha=None)

    class Sender:
        seq, last_payload = 0, b""

        def __init__(self):
            self.sent = []

        def send(self, q, **k):
            self.sent.append((np.array(q), k["tracking_status"]))
            self.seq += 1

        def poll_status(self):
            return None

    rt = Retargeter(HAND, cutoff_hz=0)
    rest = rt.step(None).q  # what the robot is told before any hand is seen
    sender = Sender()
    frames = [SimpleNamespace(groundtruth=None) for _ in statuses]
    pipeline.run_pipeline(frames, Tracker(), rt, sender, None)
    assert [s for _, s in sender.sent] == statuses  # every frame sends, with its status
    qs = [q for q, _ in sender.sent]
    for k in range(3):  # lost, then a cold start's first fits: the robot holds
        assert np.array_equal(qs[k], rest), k
    assert np.abs(qs[3] - rest).max() > 0.05  # the first tracked frame moves it towards the fist
    assert np.array_equal(qs[5], qs[4])  # lost again: held where it was
