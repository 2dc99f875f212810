"""A left robot hand driven end to end: a left synthetic hand → the tracker's --side left path →
the retargeter with configs/hands/allegro_left.yaml, against the right twin on the mirrored motion."""
import json

import numpy as np
import pytest

from retarget.retargeter import Retargeter
from tracker.paths import REPO_ROOT, shared_path

HANDS = REPO_ROOT / "configs" / "hands"
pytestmark = pytest.mark.skipif(not shared_path("data", "urdf").is_dir(), reason="shared URDFs not present")
FRAMES = 16


def test_left_allegro_follows_a_left_hand_tracked_with_side_left(tmp_path):
    """The human posture is anatomical (the same θ for a left and a right hand): the left Allegro on
    the left-tracked states must take the mirror image of what its right twin takes on them."""
    from teleop.cli import main

    states = tmp_path / "left.jsonl"
    assert main(["track", f"synthetic:frames={FRAMES},seed=3,side=left,exit_every=0", "--side", "left",
                 "--out", str(states)]) == 0
    tracked = [json.loads(x)["status"] for x in states.read_text().splitlines()]
    assert all(s != "lost" for s in tracked)
    rows = {}
    for hand in ("allegro_left", "allegro_right"):
        q = tmp_path / f"{hand}.jsonl"
        assert main(["retarget", str(states), "--hand", str(HANDS / f"{hand}.yaml"), "--out", str(q),
                     "--cutoff", "0"]) == 0
        rows[hand] = [json.loads(x) for x in q.read_text().splitlines()]
    left, right = rows["allegro_left"], rows["allegro_right"]
    # a cold start's first fit (init) holds the robot; every tracked frame moves it
    assert [r["status"] for r in left] == ["ok" if s == "tracking" else "held" for s in tracked]
    keep = [k for k, s in enumerate(tracked) if s == "tracking"]
    assert len(keep) >= FRAMES - 2
    left, right = [left[k] for k in keep], [right[k] for k in keep]
    rl, rr = Retargeter(HANDS / "allegro_left.yaml", cache=False), Retargeter(HANDS / "allegro_right.yaml", cache=False)
    assert rl.targets.handedness == -1 and rr.targets.handedness == 1
    mirror = np.diag([1.0, -1.0, 1.0])  # the Allegro's left URDF is its right one mirrored in the palm's y
    order = [rl.robot.human_fingers.index(h) for h in rr.robot.human_fingers]  # the same human finger
    gaps = np.array([np.linalg.norm(rl.robot.fingertips(np.asarray(a["q"]))[order] @ mirror
                                    - rr.robot.fingertips(np.asarray(b["q"])), axis=1)
                     for a, b in zip(left, right)])
    # the twins differ a little (the left thumb is not an exact mirror); a wrong side or finger map
    # puts fingertips centimetres apart
    assert np.median(gaps, axis=0).max() < 0.008, np.round(np.median(gaps, axis=0), 4)
    # the robot fingers move with the human motion (not a constant posture)
    q = np.array([r["q"] for r in left])
    assert np.ptp(q, axis=0).max() > 0.2
