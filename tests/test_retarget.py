import numpy as np
import pytest

from retarget.default_urdf import default_hand_urdf, default_urdf_path
from retarget.retargeter import Retargeter, TargetMap, human_tip_vectors, ik_solve
from retarget.robot_hand import RobotHand, RobotHandConfig
from tracker.errors import InputError
from tracker.model.hand_model import HandModel
from tracker.paths import REPO_ROOT, shared_path

HANDS = REPO_ROOT / "configs" / "hands"
THIRD_PARTY = ["allegro_right", "allegro_left", "shadow_right", "inspire_right", "inspire_left"]


def _hands():
    out = ["default"]
    if shared_path("data", "urdf").is_dir():
        out += THIRD_PARTY
    return out


def test_shipped_default_urdf_is_the_generated_one():
    assert default_urdf_path().read_text() == default_hand_urdf()


@pytest.mark.parametrize("name", ["default"] + THIRD_PARTY)
def test_fingertip_jacobians_match_finite_differences(name, rng):
    if name != "default" and not shared_path("data", "urdf").is_dir():
        pytest.skip("shared URDFs not present")
    h = RobotHand(RobotHandConfig.load(HANDS / f"{name}.yaml"))
    for _ in range(3):
        q = rng.uniform(h.lower, h.upper)
        _, J = h.fingertip_jacobians(q)
        Jn = np.zeros_like(J)
        for k in range(h.n):
            d = np.zeros(h.n)
            d[k] = 1e-6
            Jn[:, :, k] = (h.fingertips(q + d) - h.fingertips(q - d)) / 2e-6
        np.testing.assert_allclose(J, Jn, atol=1e-7)


@pytest.mark.parametrize("name", ["default"] + THIRD_PARTY)
def test_round_trip_robot_posture_fk_retarget(name, rng):
    """dex-retargeting's test: robot postures → FK → fingertip targets → retarget → compare."""
    if name != "default" and not shared_path("data", "urdf").is_dir():
        pytest.skip("shared URDFs not present")
    h = RobotHand(RobotHandConfig.load(HANDS / f"{name}.yaml"))
    errs = []
    for _ in range(12):
        q = rng.uniform(h.lower + 0.1 * (h.upper - h.lower), h.upper - 0.1 * (h.upper - h.lower))
        targets = h.fingertips(q)
        start = h.clamp(q + rng.normal(0, 0.15, h.n))  # a warm start one frame away
        q_hat = ik_solve(h, targets, start, iterations=30)
        assert np.all(q_hat >= h.lower - 1e-12) and np.all(q_hat <= h.upper + 1e-12)
        errs.append(np.linalg.norm(h.fingertips(q_hat) - targets, axis=1).max() * 1000)
    assert np.median(errs) < 1.0, errs


def test_mimic_joints_follow_their_source():
    if not shared_path("data", "urdf").is_dir():
        pytest.skip("shared URDFs not present")
    h = RobotHand(RobotHandConfig.load(HANDS / "inspire_right.yaml"))
    assert h.n == 6 and len(h.mimic) == 6
    q = h.safe
    full = h.full(q)
    idx = {j: i for i, j in enumerate(h.joint_names)}
    for j, (src, mult, off) in h.mimic.items():
        assert full[idx[j]] == pytest.approx(mult * q[h.actuated.index(src)] + off)


def test_retargeter_stays_within_limits_filters_and_holds_on_nan():
    rt = Retargeter(HANDS / "default.yaml", cache=False)
    h = rt.robot
    th = np.zeros(28)
    r = rt.step(th, t=0.0)
    assert r.status == "ok" and np.all(r.q >= h.lower) and np.all(r.q <= h.upper)
    th2 = th.copy()
    th2[6:] = np.clip(1.2, HandModel().lower[6:], HandModel().upper[6:])  # a sudden fist
    r2 = rt.step(th2, t=1 / 30)
    assert np.abs(r2.q - r.q).max() <= rt.max_velocity / 30 + 1e-9  # rate limited
    bad = th.copy()
    bad[10] = np.nan
    r3 = rt.step(bad, t=2 / 30)
    assert r3.status == "held" and "finite" in r3.reason
    np.testing.assert_array_equal(r3.q, r2.q)
    assert rt.lag_ms == pytest.approx(1000 / (2 * np.pi * 8.0))


def test_open_hand_maps_onto_the_open_robot_hand():
    h = RobotHand(RobotHandConfig.load(HANDS / "default.yaml"))
    tm = TargetMap(h, HandModel())
    t = tm.targets(human_tip_vectors(HandModel(), np.zeros(28), h.human_fingers))
    # the fingertip centroid is aligned by construction; each fingertip lands within 2.5 cm
    assert np.linalg.norm(t.mean(0) - h.fingertips(h.clamp(np.zeros(h.n))).mean(0)) < 1e-9
    assert np.linalg.norm(t - h.fingertips(h.clamp(np.zeros(h.n))), axis=1).max() < 0.025


def _write(tmp_path, text, name="hand.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_bad_configs_name_the_file_and_field(tmp_path):
    urdf = default_urdf_path()
    base = f"urdf: {urdf}\npalm_frame: palm\nfingers:\n  thumb: {{tip_frame: thumb_tip, human: thumb}}\n  index: {{tip_frame: index_tip, human: index}}\n"
    with pytest.raises(InputError, match="not found"):
        RobotHandConfig.load(tmp_path / "none.yaml")
    with pytest.raises(InputError, match="field 'urdf': file not found"):
        RobotHandConfig.load(_write(tmp_path, base.replace(str(urdf), "missing.urdf")))
    (tmp_path / "broken.urdf").write_text("<robot name='x'><link name='a'>")
    with pytest.raises(InputError, match="does not parse"):
        RobotHand(RobotHandConfig.load(_write(tmp_path, base.replace(str(urdf), str(tmp_path / "broken.urdf")))))
    with pytest.raises(InputError, match="tip_frame: frame 'nope'"):
        RobotHand(RobotHandConfig.load(_write(tmp_path, base.replace("index_tip,", "nope,"))))
    with pytest.raises(InputError, match="mapped twice"):
        RobotHandConfig.load(_write(tmp_path, base.replace("human: index", "human: thumb")))
    with pytest.raises(InputError, match=r"unknown key\(s\) \['colour'\]"):
        RobotHandConfig.load(_write(tmp_path, base + "colour: red\n"))
    with pytest.raises(InputError, match="palm_frame"):
        RobotHand(RobotHandConfig.load(_write(tmp_path, base.replace("palm_frame: palm", "palm_frame: wrist"))))
    with pytest.raises(InputError, match="not valid YAML"):
        RobotHandConfig.load(_write(tmp_path, "urdf: [\n"))
    with pytest.raises(InputError, match="joint_overrides.bogus"):
        RobotHand(RobotHandConfig.load(_write(tmp_path, base + "joint_overrides: {bogus: {lower: 0}}\n")))
    for extra, field in (("hand_axes: sideways\n", "field 'hand_axes' must be"),
                         ("hand_axes: {distal: [1, 0, 0]}\n", "field 'hand_axes' must be"),
                         ("hand_axes: {distal: [0, 0, 0], radial: [0, 1, 0]}\n", "field 'hand_axes.distal'"),
                         ("hand_axes: {distal: [1, 0], radial: [0, 1, 0]}\n", "field 'hand_axes.distal'"),
                         ("hand_axes: {distal: [1, 0, 0], radial: [x, 1, 0]}\n", "field 'hand_axes.radial'"),
                         ("hand_axes: {distal: [1, 0, 0], radial: [2, 0, 0]}\n", "must not be parallel"),
                         ("hand_axes: {distal: [1, 0, 0], radial: [0, 1, 0], dorsal: [1, 1, 0.1]}\n",
                          "field 'hand_axes.dorsal'.*palm's plane"),
                         ("driver: dynamixel\n", "field 'driver' must be a mapping"),
                         ("self_collision: yes please\n", "field 'self_collision' must be true or false")):
        with pytest.raises(InputError, match=field):
            RobotHandConfig.load(_write(tmp_path, base + extra))


def test_joint_overrides_narrow_the_urdf_limits(tmp_path):
    p = _write(tmp_path, f"urdf: {default_urdf_path()}\npalm_frame: palm\nfingers:\n"
                         "  thumb: {tip_frame: thumb_tip, human: thumb}\n  index: {tip_frame: index_tip, human: index}\n"
                         "joint_overrides: {index_flex1: {lower: 0.1, upper: 5.0}}\n")
    h = RobotHand(RobotHandConfig.load(p))
    i = h.actuated.index("index_flex1")
    assert h.lower[i] == pytest.approx(0.1) and h.upper[i] == pytest.approx(1.6)  # never beyond the URDF


def test_synergy_map_is_cached_and_invalidated_by_config_changes(tmp_path, monkeypatch):
    import shutil

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    hands = tmp_path / "hands"
    shutil.copytree(HANDS / "default_hand", hands / "default_hand")
    cfg = hands / "default.yaml"
    cfg.write_text((HANDS / "default.yaml").read_text())
    a = Retargeter(cfg)
    files = list((tmp_path / "cache" / "synergy-teleop").glob("retarget-*.npz"))
    assert len(files) == 1
    b = Retargeter(cfg)  # from the cache: the same map
    np.testing.assert_array_equal(a.map.A, b.map.A)
    cfg.write_text(cfg.read_text() + "safe_posture: {index_flex1: 0.3}\n")
    Retargeter(cfg)
    assert len(list((tmp_path / "cache" / "synergy-teleop").glob("retarget-*.npz"))) == 2
    assert b.map.explained_variance[-1] == pytest.approx(1.0)
    assert a.map.fingertip_error_mm < 15.0


def test_retarget_cli_bad_input_and_held_frames(tmp_path, capsys, caplog):
    import json

    from teleop.cli import main

    assert main(["retarget", str(tmp_path / "none.jsonl"), "--out", str(tmp_path / "o.jsonl")]) == 2
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"frame": 0, "status": "tracking", "theta": [1, 2]}\n')
    assert main(["retarget", str(bad), "--out", str(tmp_path / "o.jsonl")]) == 2
    assert "field 'theta'" in caplog.text
    bad.write_text('{"frame": 0, "theta": [0.0, 0.0]}\n')  # no status: the contract's field is named
    assert main(["retarget", str(bad), "--out", str(tmp_path / "o.jsonl")]) == 2
    assert "field 'status'" in caplog.text
    good = tmp_path / "s.jsonl"
    theta = [0.0] * 28
    nan_theta = list(theta)
    nan_theta[10] = float("nan")
    good.write_text("\n".join(json.dumps(r) for r in [
        {"frame": 0, "t_ns": 0, "status": "init", "theta": theta},
        {"frame": 1, "t_ns": 33_333_333, "status": "lost", "theta": None},
        {"frame": 2, "t_ns": 66_666_666, "status": "tracking", "theta": nan_theta},
        {"frame": 3, "t_ns": 99_999_999, "status": "tracking", "theta": theta}]) + "\n")
    capsys.readouterr()
    assert main(["retarget", str(good), "--out", str(tmp_path / "q.jsonl")]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 4 and summary["held"] == 3
    rows = [json.loads(x) for x in (tmp_path / "q.jsonl").read_text().splitlines()]
    # a cold start's first fit (init) does not move the robot; only a tracked frame does
    assert [r["status"] for r in rows] == ["held", "held", "held", "ok"]


def test_meshes_resolve_under_package_dir(tmp_path):
    """``package_dir`` is where a URDF's meshes are looked up: relative names and package:// URIs."""
    from retarget.robot_hand import RobotHandConfig, mesh_files

    src = REPO_ROOT / "configs" / "hands" / "default_hand" / "default_hand.urdf"
    urdf = src.read_text().replace(
        "</robot>", '<link name="deco"><visual><geometry><mesh filename="package://myhand/meshes/a.obj"/></geometry>'
                    '</visual><collision><geometry><mesh filename="meshes/b.stl"/></geometry></collision></link>'
                    "</robot>")
    (tmp_path / "hand.urdf").write_text(urdf)
    (tmp_path / "assets" / "meshes").mkdir(parents=True)
    (tmp_path / "assets" / "meshes" / "a.obj").write_text("v 0 0 0\n")
    cfg_text = (REPO_ROOT / "configs" / "hands" / "default.yaml").read_text().replace(
        "urdf: default_hand/default_hand.urdf", "urdf: hand.urdf\npackage_dir: assets")
    (tmp_path / "hand.yaml").write_text(cfg_text)
    found = {m.filename: m for m in mesh_files(RobotHandConfig.load(tmp_path / "hand.yaml"))}
    assert found["package://myhand/meshes/a.obj"].path == (tmp_path / "assets" / "meshes" / "a.obj").resolve()
    assert found["meshes/b.stl"].path is None and found["meshes/b.stl"].kind == "collision"
    if shared_path("data", "urdf").is_dir():
        meshes = mesh_files(RobotHandConfig.load(REPO_ROOT / "configs" / "hands" / "allegro_right.yaml"))
        assert meshes and all(m.path is not None and m.path.is_file() for m in meshes)
