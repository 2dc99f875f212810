"""`teleop hands show`: the sheet of robot hand pictures is written and shows the hand (pixels covered,
read back from the PNG), with meshes (Allegro), primitives (the default hand) and no geometry at all."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
from PIL import Image

from retarget.hand_pictures import BACKGROUND, SHEET_GESTURES, VIEWS, RobotGeometry, gesture_postures, hand_sheet
from retarget.retargeter import Retargeter
from retarget.robot_hand import RobotHand, RobotHandConfig
from tracker.paths import REPO_ROOT

from .conftest import shared_or_skip

HANDS = REPO_ROOT / "configs" / "hands"
#: a picture showing a hand covers at least this share of its pixels (measured: 7-15 %)
MIN_COVERAGE = 0.03


def covered(png, cell) -> float:
    """Share of a picture's pixels that are not background, read from the written PNG."""
    x, y, size = cell
    a = np.asarray(Image.open(png).convert("RGB"))[y:y + size, x:x + size].astype(int)
    return float((np.abs(a - np.array(BACKGROUND)).sum(axis=2) > 30).mean())


def check_sheet(res, gestures) -> None:
    assert res.path.is_file() and res.bytes == res.path.stat().st_size
    assert list(res.coverage) == list(gestures) and res.views == list(VIEWS)
    for g in gestures:
        for view in VIEWS:
            for who in ("human", "robot"):
                frac = covered(res.path, res.cells[(g, view, who)])
                assert frac > MIN_COVERAGE, (g, view, who, frac)
                # the rasteriser's own count agrees with the picture (shading never reaches white)
                assert abs(frac - res.coverage[g][view][who]) < 0.02, (g, view, who, frac)


def test_allegro_sheet_shows_its_meshes(tmp_path):
    shared_or_skip("data", "urdf", "allegro_hand")
    res = hand_sheet(HANDS / "allegro_right.yaml", tmp_path, size=96)
    assert res.geometry == "visual" and res.triangles > 10000  # the OBJ meshes, not primitives
    check_sheet(res, SHEET_GESTURES)
    w, h = Image.open(res.path).size
    assert w >= 4 * 96 and h >= len(SHEET_GESTURES) * 96
    # the robot pictures differ between gestures: the postures are the retargeter's, not one pose
    a = np.asarray(Image.open(res.path).convert("L")).astype(int)
    x0, y0, s = res.cells[("open", "palm", "robot")]
    x1, y1, _ = res.cells[("fist", "palm", "robot")]
    assert np.abs(a[y0:y0 + s, x0:x0 + s] - a[y1:y1 + s, x1:x1 + s]).mean() > 5
    assert not np.allclose(res.robot_q["open"], res.robot_q["fist"], atol=0.1)


def test_default_hand_sheet_from_primitives(tmp_path):
    res = hand_sheet(HANDS / "default.yaml", tmp_path, size=80, gestures=["open", "pinch", "thumb up"])
    assert res.geometry == "visual" and res.triangles < 5000  # cylinders and a box made by trimesh
    check_sheet(res, ["open", "pinch", "thumb up"])


def _bare_hand(tmp_path, source_yaml, urdf_text) -> RobotHandConfig:
    """A copy of a hand config whose URDF is ``urdf_text`` (written beside it, no meshes folder)."""
    (tmp_path / "hand.urdf").write_text(urdf_text)
    text = re.sub(r"(?m)^urdf:.*$", "urdf: hand.urdf", source_yaml.read_text())
    text = re.sub(r"(?m)^package_dir:.*$", "", text)
    (tmp_path / "hand.yaml").write_text(text)
    return RobotHandConfig.load(tmp_path / "hand.yaml")


def test_hand_without_geometry_is_drawn_as_capsules(tmp_path):
    urdf = (HANDS / "default_hand" / "default_hand.urdf").read_text()
    bare = re.sub(r"(?s)<(visual|collision)>.*?</\1>", "", urdf)
    assert "<visual>" not in bare and "<collision>" not in bare
    cfg = _bare_hand(tmp_path, HANDS / "default.yaml", bare)
    geo = RobotGeometry(RobotHand(cfg))
    assert geo.source == "capsules" and not geo.parts
    rt = Retargeter(cfg, method="ik")
    res = hand_sheet(cfg, tmp_path / "out", size=80, gestures=["open", "fist"], retargeter=rt)
    assert res.geometry == "capsules"
    check_sheet(res, ["open", "fist"])


def test_missing_meshes_fall_back(tmp_path):
    """The Allegro URDF without its meshes folder: neither visual nor collision meshes load."""
    src = shared_or_skip("data", "urdf", "allegro_hand", "allegro_hand_right.urdf")
    cfg = _bare_hand(tmp_path, HANDS / "allegro_right.yaml", src.read_text())
    geo = RobotGeometry(RobotHand(cfg))
    assert geo.source == "capsules"
    V, F, L = geo.posed(RobotHand(cfg).safe)
    assert len(F) and np.isfinite(V).all() and np.ptp(V, axis=0).max() > 0.1  # a hand-sized figure


def test_gestures_and_unknown_gesture():
    from tracker.errors import InputError

    post = gesture_postures()
    assert list(post) == list(SHEET_GESTURES) and all(p.shape == (22,) for p in post.values())
    assert not np.allclose(post["tripod"], post["pinch"])
    with pytest.raises(InputError, match="unknown gesture"):
        gesture_postures(["wave"])


def test_cli_hands_show_and_check_out(tmp_path, capsys):
    from teleop.cli import main

    assert main(["hands", "show", str(HANDS / "default.yaml"), "--out", str(tmp_path / "a"), "--size", "64",
                 "--gesture", "open", "--gesture", "fist", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (tmp_path / "a" / "default_hand.png").is_file() and out["gestures"] == ["open", "fist"]
    assert out["min_robot_coverage"] > MIN_COVERAGE and set(out["coverage"]["fist"]) == set(VIEWS)
    assert main(["hands", "check", str(HANDS / "default.yaml"), "--out", str(tmp_path / "b"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["sheet"] == str(tmp_path / "b" / "default_hand.png") and (tmp_path / "b" / "default_hand.png").is_file()
    assert main(["hands", "show", str(HANDS / "default.yaml"), "--out", str(tmp_path / "c"), "--gesture", "wave"]) == 2


def test_a_missing_visual_mesh_falls_back_for_its_link_alone(tmp_path, caplog):
    """One visual mesh missing: a WARNING naming the URDF and the mesh, that link drawn with its
    collision geometry, every other link with its visual mesh; `hands check` lists it in its warnings."""
    import logging

    from retarget.hand_report import check_hand

    src = shared_or_skip("data", "urdf", "allegro_hand", "allegro_hand_right.urdf")
    text = src.read_text()
    assert '"meshes/visual/link_1.0.obj"' in text  # (the index, middle and ring fingers' second link)
    (tmp_path / "hand.urdf").write_text(text.replace('"meshes/visual/link_1.0.obj"', '"meshes/visual/gone.obj"'))
    import xml.etree.ElementTree as ET

    lost = {link.get("name") for link in ET.parse(tmp_path / "hand.urdf").getroot().iter("link")
            for v in link.iter("visual") for m in v.iter("mesh") if "gone.obj" in m.get("filename", "")}
    assert lost
    yaml = re.sub(r"(?m)^urdf:.*$", f"urdf: hand.urdf\npackage_dir: {src.parent}", (HANDS / "allegro_right.yaml").read_text())
    (tmp_path / "hand.yaml").write_text(yaml)
    cfg = RobotHandConfig.load(tmp_path / "hand.yaml")
    with caplog.at_level(logging.WARNING, logger="retarget.hand_pictures"):
        geo = RobotGeometry(RobotHand(cfg))
    assert any(r.levelno == logging.WARNING and "hand.urdf" in r.getMessage() and "gone.obj" in r.getMessage()
               for r in caplog.records)
    assert geo.source == "visual+collision"
    by_link = {}
    for p in geo.parts:
        by_link.setdefault(p.link, set()).add(p.model)
    assert {k for k, m in by_link.items() if 1 in m} == lost  # collision geometry for the links that lost theirs
    assert all(by_link[k] == {1} for k in lost)
    assert sum(1 for m in by_link.values() if m == {0}) >= 10  # the others keep their visual meshes
    assert geo.triangles > 10000
    r = check_hand(tmp_path / "hand.yaml")
    assert any("gone.obj" in w for w in r["warnings"])


def test_capsule_fallback_counts_what_it_draws(tmp_path):
    urdf = (HANDS / "default_hand" / "default_hand.urdf").read_text()
    bare = re.sub(r"(?s)<(visual|collision)>.*?</\1>", "", urdf)
    cfg = _bare_hand(tmp_path, HANDS / "default.yaml", bare)
    h = RobotHand(cfg)
    geo = RobotGeometry(h)
    assert geo.source == "capsules" and geo.triangles == len(geo.posed(h.safe)[1]) > 0


def test_the_sheets_pinch_and_tripod_close_the_human_tips():
    """The sheet's "pinch" is a pinch (thumb and index tips 5 mm apart, not the tracker's 36 mm
    gesture) and its tripod brings the thumb, index and middle tips together."""
    from retarget.retargeter import human_tip_vectors
    from tracker.model.hand_model import HandModel

    m = HandModel()
    post = gesture_postures(["pinch", "tripod"])
    for label, close in (("pinch", ["index"]), ("tripod", ["index", "middle"])):
        th = np.zeros(28)
        th[6:] = post[label]
        assert m.within_limits(th)
        v = human_tip_vectors(m, th, ["thumb", "index", "middle"])
        gaps = {f: np.linalg.norm(v[0] - v[i]) for i, f in ((1, "index"), (2, "middle"))}
        assert all(gaps[f] < 0.010 for f in close), (label, gaps)
        if label == "tripod":
            assert np.linalg.norm(v[1] - v[2]) < 0.020  # index and middle tips side by side
