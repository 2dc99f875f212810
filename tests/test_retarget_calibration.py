"""scale: auto and hand_axes: auto from the URDF alone: mirrored hands, a turned palm frame, and a
hand whose q = 0 is not open; the warnings of `teleop hands check`."""
import re

import numpy as np
import pytest

from retarget.calibration import axes_warnings, calibrate
from retarget.retargeter import TargetMap, human_tip_vectors
from retarget.robot_hand import RobotHand, RobotHandConfig
from tracker.model.hand_model import HandModel
from tracker.model.postures import GESTURES
from tracker.paths import REPO_ROOT, shared_path

HANDS = REPO_ROOT / "configs" / "hands"
URDFS = shared_path("data", "urdf")
DEFAULT_URDF = HANDS / "default_hand" / "default_hand.urdf"


def _config(tmp_path, urdf, fingers: dict, palm="palm", extra="", name="h.yaml"):
    lines = [f"urdf: {urdf}", f"palm_frame: {palm}", "fingers:"]
    lines += [f"  {f}: {{tip_frame: {t}, human: {hm}}}" for f, (t, hm) in fingers.items()]
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\nscale: auto\nhand_axes: auto\n" + extra)
    return RobotHand(RobotHandConfig.load(p))


DEFAULT_FINGERS = {f: (f"{f}_tip", f) for f in ("thumb", "index", "middle", "ring", "pinky")}


@pytest.mark.parametrize("hand,fingers_left", [
    ("allegro_hand", {"thumb": ("link_15.0_tip", "thumb"), "index": ("link_11.0_tip", "index"),
                      "middle": ("link_7.0_tip", "middle"), "ring": ("link_3.0_tip", "ring")}),
    ("inspire_hand", {f: (f"{f}_tip", f) for f in ("thumb", "index", "middle", "ring", "pinky")})])
def test_mirrored_urdfs_get_the_same_auto_scale_and_opposite_handedness(tmp_path, hand, fingers_left):
    if not URDFS.is_dir():
        pytest.skip("shared URDFs not present")
    right_cfg = {"allegro_hand": HANDS / "allegro_right.yaml", "inspire_hand": HANDS / "inspire_right.yaml"}[hand]
    right = RobotHand(RobotHandConfig.load(right_cfg))
    left = _config(tmp_path, URDFS / hand / f"{hand}_left.urdf", fingers_left,
                   palm=right.config.palm_frame)
    cr, cl = calibrate(right), calibrate(left)
    assert abs(cl.scale / cr.scale - 1) < 0.05, (cl.scale, cr.scale)
    assert cr.handedness == 1 and cl.handedness == -1
    tr, tl = TargetMap(left, HandModel()), TargetMap(right, HandModel())
    assert np.linalg.det(tr.R) == pytest.approx(-1) and np.linalg.det(tl.R) == pytest.approx(1)


def test_allegro_auto_scale_is_dex_retargetings_hand_set_one():
    if not URDFS.is_dir():
        pytest.skip("shared URDFs not present")
    cal = calibrate(RobotHand(RobotHandConfig.load(HANDS / "allegro_right.yaml")))
    assert cal.scale == pytest.approx(1.6, rel=0.05)


def test_a_turned_palm_frame_changes_nothing(tmp_path):
    urdf = DEFAULT_URDF.read_text().replace("</robot>", (
        '  <link name="palm_turned"/>\n  <joint name="palm_turned_joint" type="fixed"><parent link="palm"/>'
        '<child link="palm_turned"/><origin xyz="0 0 0" rpy="0.7 -1.1 2.3"/></joint>\n</robot>'))
    (tmp_path / "turned.urdf").write_text(urdf)
    a = _config(tmp_path, DEFAULT_URDF, DEFAULT_FINGERS, name="a.yaml")
    b = _config(tmp_path, tmp_path / "turned.urdf", DEFAULT_FINGERS, palm="palm_turned", name="b.yaml")
    ta, tb = TargetMap(a, HandModel()), TargetMap(b, HandModel())
    assert tb.scale == pytest.approx(ta.scale, rel=1e-9)
    # the same human posture gives the same targets, seen from the turned frame
    Mb = b.model.frames[b.palm_id].placement  # palm_turned in palm coordinates
    th = np.zeros(28)
    th[6:] = GESTURES["pinch"]
    v = human_tip_vectors(HandModel(), th, a.human_fingers)
    np.testing.assert_allclose(tb.targets(v), (ta.targets(v) - Mb.translation) @ Mb.rotation, atol=1e-9)


def test_a_hand_whose_q0_is_not_open_gets_the_same_calibration(tmp_path):
    """The default hand with every non-thumb flexion joint's zero moved 0.8 rad into the fist (the
    same hand: origin turned about the joint axis, limits shifted back)."""
    text = DEFAULT_URDF.read_text()
    for f in ("index", "middle", "ring", "pinky"):
        for j in ("flex1", "flex2"):
            pat = re.compile(rf'(<joint name="{f}_{j}".*?rpy=")0\.000000 0\.000000 0\.000000(".*?lower=")([-\d.]+)'
                             rf'(" upper=")([-\d.]+)', re.S)
            text, n = pat.subn(lambda m: f"{m[1]}0 0.8 0{m[2]}{float(m[3]) - 0.8:.4f}{m[4]}{float(m[5]) - 0.8:.4f}",
                               text)
            assert n == 1
    (tmp_path / "curled.urdf").write_text(text)
    a = _config(tmp_path, DEFAULT_URDF, DEFAULT_FINGERS, name="a.yaml")
    b = _config(tmp_path, tmp_path / "curled.urdf", DEFAULT_FINGERS, name="b.yaml")
    za, zb = a.fingertips(a.clamp(np.zeros(a.n))), b.fingertips(b.clamp(np.zeros(b.n)))
    assert np.linalg.norm(za - zb, axis=1).max() > 0.05  # q = 0 really is another posture
    ca, cb = calibrate(a), calibrate(b)
    assert cb.scale == pytest.approx(ca.scale, rel=0.03)
    assert np.linalg.norm(ca.open_tips - cb.open_tips, axis=1).max() < 0.010  # grid search: millimetres
    # measured: the straight fingers found from the curled zero lean ~4.5 deg dorsally as a whole
    # (only the palm origin tells such a lean apart); a wrong open hand is tens of degrees off
    for k in ("distal", "radial", "dorsal"):
        assert getattr(ca, k) @ getattr(cb, k) > np.cos(np.radians(6)), k
    assert any("q = 0 is not an open hand" in n for n in cb.notes)


def test_check_warns_about_axes_and_scale_that_disagree_with_the_geometry(tmp_path):
    h = _config(tmp_path, DEFAULT_URDF, DEFAULT_FINGERS)
    cal = calibrate(h)
    assert axes_warnings(cal, None, None, "h.yaml") == []
    w = axes_warnings(cal, {"distal": [0, 0, 1], "radial": [0, 1, 0]}, 3.0, "h.yaml")
    assert any("hand_axes.distal" in x and "set hand_axes: auto" in x for x in w)
    assert any("scale 3" in x and "set scale: auto" in x for x in w)


def test_hands_check_reports_side_axes_and_per_finger_errors(tmp_path, monkeypatch):
    from retarget.hand_report import check_hand

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    r = check_hand(HANDS / "default.yaml")
    assert r["side"] == "right" and r["warnings"] == []
    assert set(r["synergy_map_fingertip_error_mm_per_finger"]) == {"thumb", "index", "middle", "ring", "pinky"}
    bad = tmp_path / "bad.yaml"
    bad.write_text((HANDS / "default.yaml").read_text().replace("default_hand/default_hand.urdf", str(DEFAULT_URDF))
                   .replace("hand_axes: auto", "hand_axes: {distal: [0, 1, 0], radial: [1, 0, 0]}"))
    r = check_hand(bad)
    assert any("hand_axes.distal" in w for w in r["warnings"])
    assert any("misses its targets" in w for w in r["warnings"])


def _need_shared(path):
    if path.stem != "default" and not shared_path("data", "urdf").is_dir():
        pytest.skip("shared URDFs not present")


@pytest.mark.parametrize("path", sorted(HANDS.glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_configs_check_without_warnings(path):
    """`teleop hands check` on every shipped config: no warnings (a finger the hand cannot bring to
    its targets, Inspire's thumb, is a note on the hand's reach), the side from the geometry."""
    from retarget.hand_report import check_hand

    _need_shared(path)
    r = check_hand(path)
    assert r["warnings"] == [], r["warnings"]
    assert r["side"] == r["side_from_hand_axes"] == ("left" if "left" in path.stem else "right")


def _allegro_variant(tmp_path, name, **replace):
    src = HANDS / "allegro_right.yaml"
    _need_shared(src)
    text = src.read_text().replace("../../../shared", str(shared_path()))
    for a, b in replace.items():
        text = text.replace(a, b)
    p = tmp_path / f"{name}.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("a, b", [("link_15.0_tip", "link_3.0_tip"), ("link_3.0_tip", "link_11.0_tip")],
                         ids=["thumb-index", "index-ring"])
def test_check_warns_on_swapped_tip_frames(tmp_path, a, b):
    from retarget.hand_report import check_hand

    src = HANDS / "allegro_right.yaml"
    _need_shared(src)
    text = src.read_text().replace("../../../shared", str(shared_path()))
    text = text.replace(a, "@@").replace(b, a).replace("@@", b)
    p = tmp_path / "swapped.yaml"
    p.write_text(text)
    assert check_hand(p, cache=False)["warnings"]


def test_check_warns_on_axes_turned_90_degrees(tmp_path):
    """Allegro's geometry gives distal +z, radial +y: the same axes turned 90 deg about the dorsal axis."""
    from retarget.hand_report import check_hand

    p = _allegro_variant(tmp_path, "turned", **{"hand_axes: auto": "hand_axes: {distal: [0, 1, 0], radial: [0, 0, -1]}"})
    r = check_hand(p, cache=False)
    assert any("hand_axes.distal" in w for w in r["warnings"]) and any("hand_axes.radial" in w for w in r["warnings"])
    assert r["side"] == r["side_from_hand_axes"] == "right"


def test_check_reports_the_geometrys_side_and_warns_when_the_axes_imply_the_other(tmp_path):
    from retarget.hand_report import check_hand

    p = _allegro_variant(tmp_path, "flipped", **{"hand_axes: auto": "hand_axes: {distal: [0, 1, 0], radial: [0, 0, 1]}"})
    r = check_hand(p, cache=False)
    assert r["side"] == "right" and r["side_from_hand_axes"] == "left"
    assert any("make this a left hand but the fingers' geometry is a right hand" in w for w in r["warnings"])
