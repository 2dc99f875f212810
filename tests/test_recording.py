"""Session recordings: round trip, the mcap library's own readers, crash recovery, broken files,
rollover, latency tests on a recording, and a killed demo's child processes."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from teleop.mcap_read import Recording, recording_info, recover
from teleop.messages import JointCommand, joint_states
from teleop.recorder import Recorder, RecorderConfig
from teleop.replay import McapSource, recorded_commands
from tracker.camera import Intrinsics
from tracker.errors import InputError
from tracker.frame import Frame
from tracker.sources import open_source
from tracker.paths import REPO_ROOT

from .conftest import assert_delivered


def _command(i: int) -> bytes:
    c = JointCommand(seq=i, source_t_ns=1000 + i, sent_t_ns=2000 + i, hand="h", tracking_status="tracking")
    c.joints.CopyFrom(joint_states(["a", "b"], np.array([0.1 * i, -0.2 * i]), 3000 + i))
    return c.SerializeToString()


def _record(path, frames, **cfg):
    with Recorder(path, RecorderConfig(**cfg), {"session": {"test": True}}) as rec:
        for fr in frames:
            rec.frame(fr, None, _command(fr.index), {"source_t_ns": 10**18 + fr.index * 33_000_000,
                                                     "track_ms": 1.5, "seq": fr.index})
    return rec.stats


def _assert_same_frame(a: Frame, b: Frame) -> None:
    assert a.index == b.index and a.t_ns == b.t_ns and a.intrinsics == b.intrinsics
    assert a.depth.dtype == b.depth.dtype and np.array_equal(a.depth, b.depth)
    assert (a.color is None) == (b.color is None)
    if a.color is not None:
        assert np.array_equal(a.color, b.color)
    if a.groundtruth is not None:
        assert np.array_equal(a.groundtruth.theta, b.groundtruth.theta)
        assert np.array_equal(a.groundtruth.keypoints_m, b.groundtruth.keypoints_m)


@pytest.fixture(scope="module")
def synthetic_frames():
    return list(open_source("synthetic:frames=12,seed=3,motion=mixed"))


def test_round_trip_is_exact_for_frames_and_commands(tmp_path, synthetic_frames):
    path = tmp_path / "s.mcap"
    st = _record(path, synthetic_frames)
    assert st.frames == 12 and not st.dropped
    back = list(McapSource(path))
    assert len(back) == 12
    for a, b in zip(synthetic_frames, back):
        _assert_same_frame(a, b)
    assert [c.payload for c in recorded_commands(path)] == [_command(i) for i in range(12)]
    # Kinect-model frames travel as 16-bit raw disparity (half the bytes of float depth)
    assert "/camera/disparity" in recording_info(path)["topics"]


def test_round_trip_of_float_depth_without_raw_data(tmp_path):
    rng = np.random.default_rng(0)
    intr = Intrinsics(64, 48, 60.0, 60.0, 32.0, 24.0)
    frames = [Frame(i, rng.uniform(0.4, 1.5, (48, 64)).astype(np.float32), intr,
                    rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), 5_000 + i) for i in range(4)]
    _record(tmp_path / "f.mcap", frames, compression="zstd")
    back = list(McapSource(tmp_path / "f.mcap"))
    for a, b in zip(frames, back):
        _assert_same_frame(a, b)
    assert "/camera/depth" in recording_info(tmp_path / "f.mcap")["topics"]


def test_files_open_with_the_mcap_library_readers(tmp_path, synthetic_frames):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    path = tmp_path / "s.mcap"
    _record(path, synthetic_frames[:5])
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        # disparity, colour, calibration, ground truth, command, timing
        assert summary.statistics.message_count == 5 * 6
        decoded = {}
        for schema, channel, message, proto in reader.iter_decoded_messages():
            decoded.setdefault(channel.topic, []).append(proto)
        meta = {m.name for m in reader.iter_metadata()}
    assert {"session", "camera", "recorder"} <= meta
    # colour in chunks of its own, uncompressed; everything else lz4
    comps = {ci.compression for ci in summary.chunk_indexes}
    assert comps == {"lz4", ""} and len(summary.chunk_indexes) == 10
    assert len(decoded["/camera/color"]) == 5 and decoded["/camera/color"][0].encoding == "rgb8"
    assert decoded["/camera/disparity"][0].encoding == "16UC1"
    assert decoded["/robot/command"][3].seq == 3 and decoded["/pipeline/timing"][2].track_ms == 1.5


def test_truncated_random_and_empty_files_give_clear_errors(tmp_path, synthetic_frames, capsys):
    from teleop.cli import main

    good = tmp_path / "good.mcap"
    _record(good, synthetic_frames)
    data = good.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rec = Recording(cut)
    msgs = rec.read_all()
    assert "ends inside a record" in rec.report.problem and str(cut) in rec.report.problem
    back = list(McapSource(cut))
    assert 3 <= len(back) < 12  # what could be read, in order, exactly
    for a, b in zip(synthetic_frames, back):
        _assert_same_frame(a, b)
    assert len(msgs) > 0
    assert main(["mcap", "info", str(cut)]) == 3
    assert "problem" in capsys.readouterr().out

    noise = tmp_path / "noise.mcap"
    noise.write_bytes(np.random.default_rng(1).integers(0, 256, 100_000, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match="not an MCAP file"):
        Recording(noise)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        McapSource(empty)
    with pytest.raises(InputError, match="no such recording"):
        recording_info(tmp_path / "missing.mcap")
    # a flipped byte inside a chunk fails its CRC: reading stops there with a message
    bad = bytearray(data)
    bad[len(data) // 2] ^= 0xFF
    (tmp_path / "flip.mcap").write_bytes(bytes(bad))
    rec = Recording(tmp_path / "flip.mcap")
    rec.read_all()
    assert rec.report.problem


def test_rollover_continues_in_numbered_files(tmp_path, synthetic_frames):
    path = tmp_path / "r.mcap"
    st = _record(path, synthetic_frames, rollover_mb=2.0)
    assert len(st.files) >= 3 and st.files[1].endswith("r_001.mcap")
    for f in st.files:
        assert recording_info(f)["complete"] if f == st.files[-1] else Recording(f).read_all() is not None
    back = list(McapSource(path))
    assert [f.index for f in back] == list(range(12))
    for a, b in zip(synthetic_frames, back):
        _assert_same_frame(a, b)


CHILD = """
import sys, time
from tracker.sources import open_source
from teleop.recorder import Recorder, RecorderConfig
rec = Recorder(sys.argv[1], RecorderConfig())
for fr in open_source("synthetic:frames=400,seed=3,motion=mixed"):
    rec.frame(fr)
    while rec.stats.frames < fr.index + 1:  # written and flushed to the OS by the recorder thread
        time.sleep(0.001)
    print(fr.index, flush=True)
"""


def test_sigkill_recording_is_recovered_up_to_its_last_complete_chunk(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "killed.mcap"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True,
                             cwd=str(REPO_ROOT))
    last = -1
    while last < 15:
        line = child.stdout.readline()
        assert line, "the recording child died"
        last = int(line)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    info = recording_info(path)
    assert not info["complete"]
    fixed = tmp_path / "fixed.mcap"
    rep = recover(path, fixed)
    assert rep.messages >= 3 * (last + 1)
    with open(fixed, "rb") as f:  # any MCAP reader opens the recovered file, summary and all
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == rep.messages
    back = list(McapSource(fixed))
    assert [f.index for f in back] == list(range(len(back))) and len(back) >= last + 1
    src = open_source("synthetic:frames=400,seed=3,motion=mixed")  # the child's frames
    for b in back:  # nothing before the last complete chunk is lost
        _assert_same_frame(src.frame(b.index), b)


@pytest.fixture(scope="module")
def demo_recording(tmp_path_factory):
    from teleop.cli import main

    path = tmp_path_factory.mktemp("rec") / "demo.mcap"
    assert main(["demo", "--seconds", "2", "--record", str(path), "--json"]) == 0
    return path


def test_demo_records_every_topic(demo_recording):
    info = recording_info(demo_recording)
    assert info["complete"] and not info["problems"]
    for topic in ("/camera/disparity", "/camera/color", "/camera/calibration", "/hand/points", "/hand/transforms",
                  "/hand/state", "/robot/command", "/robot/status", "/pipeline/timing", "/groundtruth/hand"):
        assert topic in info["topics"], topic
    assert {"session", "camera", "tracker", "robot_hand", "robot_info", "recorder"} <= set(info["metadata"])
    n = info["topics"]["/camera/calibration"]["count"]
    # every frame the pipeline handled is in the file (the rate itself is the demo test's business)
    md = Recording(demo_recording)
    md.read_all()
    assert n >= 20 and md.metadata["recorder"]["frames"] == n and not md.metadata["recorder"]["dropped"]
    assert info["topics"]["/robot/command"]["count"] == n and info["topics"]["/pipeline/timing"]["count"] == n
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    tfs = [FrameTransforms.FromString(m.data) for m in Recording(demo_recording).messages({"/hand/transforms"})]
    assert tfs and all(len(t.transforms) == 17 for t in tfs)
    q = tfs[-1].transforms[5].rotation
    assert abs(q.w ** 2 + q.x ** 2 + q.y ** 2 + q.z ** 2 - 1) < 1e-9


def test_retrack_of_a_recording_reproduces_it(demo_recording, capsys):
    from teleop.cli import main

    n = min(20, recording_info(demo_recording)["topics"]["/camera/calibration"]["count"])
    assert main(["replay", str(demo_recording), "--retrack", "--fast", "--frames", "20", "--hand",
                 str(REPO_ROOT / "configs/hands/default.yaml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["frames"] == n and out["status_agreement"] == 1.0
    assert out["keypoint_change_mm"]["p95"] < 1e-6 and out["command_change_rad_max"]["p95"] < 1e-9


def test_latency_on_a_recording_reports_every_stage(demo_recording, tmp_path, capsys):
    from teleop.cli import main

    png = tmp_path / "lat.png"
    n = min(25, recording_info(demo_recording)["topics"]["/camera/calibration"]["count"])
    assert main(["latency", str(demo_recording), "--json", "--frames", "25", "--plot", str(png),
                 "--stall-check", "0.5"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["frames"] == n and out["rate_hz"] > 0  # every frame asked for, up to the recording's end
    for stage in ("track", "retarget", "publish", "total", "transport"):
        assert set(out["stages"][stage]) == {"p50", "p95", "p99", "max"}
        assert all(v is not None and v >= 0 for v in out["stages"][stage].values()), stage
    e = out["e2e_ms"]
    assert e["p50"] <= e["p95"] <= e["p99"] <= e["max"] and e["p50"] >= out["stages"]["transport"]["p50"]
    assert out["commands_sent"] == n and not out["commands_rejected"]
    assert_delivered(out["commands_sent"], out["commands_received"])
    assert out["recorded"]["stages"]["total"]["p50"] > 0 and out["recorded"]["e2e_ms"]["p50"] > 0
    assert png.stat().st_size > 10_000
    st = out["machine_stalls"]
    assert st["seconds"] == 0.5 and st["periods"] == 15
    assert 0 <= st["periods_with_gap_over_15ms"] <= st["periods_with_gap_over_10ms"] <= st["periods_with_gap_over_5ms"] <= 1


def test_republish_sends_the_recorded_commands_to_a_bridge(demo_recording, capsys):
    from teleop.cli import main

    assert main(["replay", str(demo_recording), "--republish", "--rate", "4", "--hand",
                 str(REPO_ROOT / "configs/hands/default.yaml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert not out["rejected"] and out["accepted"] == out["commands_received"], out
    assert_delivered(out["commands_sent"], out["commands_received"]), out


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                if int(fields[1]) == pid:
                    out.append(int(d))
            except (OSError, IndexError):
                pass
    return out


def _cmdline(pid: int) -> str:
    """A process's command line, or "" where it has exited since it was listed."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().decode(errors="replace")
    except OSError:
        return ""


def _running(pid: int) -> bool:
    """Whether a process exists and is not a zombie (False where it exits while being read)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def test_a_killed_demo_leaves_no_bridge_or_camera_process(tmp_path):
    demo = subprocess.Popen([sys.executable, "-m", "teleop.cli", "demo", "--seconds", "0", "--record",
                             str(tmp_path / "k.mcap")], cwd=str(REPO_ROOT), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    kids: list[int] = []
    try:
        while time.monotonic() < deadline:
            kids = [k for k in _children(demo.pid) if "python" in _cmdline(k)]
            if len(kids) >= 2 and (tmp_path / "k.mcap").exists() and (tmp_path / "k.mcap").stat().st_size > 2_000_000:
                break
            time.sleep(0.2)
        assert len(kids) >= 2, "the demo did not start its bridge and camera processes"
    finally:
        # killed here in any case: a failure above must not leave a demo running (its
        # camera took most of a core for the rest of a CI run once)
        os.kill(demo.pid, signal.SIGKILL)
        demo.wait()
    t0 = time.monotonic()
    while any(_running(k) for k in kids) and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    alive = [k for k in kids if _running(k)]
    gone_after = time.monotonic() - t0
    for k in alive:
        os.kill(k, signal.SIGKILL)
    assert not alive and gone_after < 5.0, f"children {alive} outlived the killed demo"
    fixed = tmp_path / "fixed.mcap"
    assert recover(tmp_path / "k.mcap", fixed).messages > 0


def test_foxglove_live_server_advertises_the_recorded_channels(tmp_path, synthetic_frames):
    import base64
    import socket

    from teleop.recorder import LiveServer

    live = LiveServer(port=0)
    s = socket.create_connection(("127.0.0.1", live.port), timeout=5)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
    rec = Recorder(tmp_path / "live.mcap", RecorderConfig(), live=live)
    for fr in synthetic_frames[:3]:
        rec.frame(fr)
    got = b""
    deadline = time.monotonic() + 5
    while b"/camera/color" not in got and time.monotonic() < deadline:
        try:
            got += s.recv(65536)
        except socket.timeout:
            break
    rec.close()
    assert got.startswith(b"HTTP/1.1 101") and b'"op":"advertise"' in got
    assert b"/camera/color" in got and b"foxglove.RawImage" in got


@pytest.mark.parametrize("side", ["right", "left"])
def test_bone_transforms_are_the_model_frames(side):
    from teleop.mcap_schema import transforms_message
    from tracker.model.hand_model import BONE_NAMES, HandModel
    from tracker.model.postures import GESTURES
    from tracker.model.rotations import quat_to_matrix, quats_from_matrices

    rng = np.random.default_rng(4)
    Rs = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(200)])
    Rs[np.linalg.det(Rs) < 0] *= -1
    q = quats_from_matrices(Rs)
    assert np.allclose([quat_to_matrix(x) for x in q], Rs, atol=1e-12) and (q[:, 0] >= 0).all()
    model = HandModel(side=side)
    posture = GESTURES["fist"]
    theta = np.concatenate([[0.01, -0.02, 0.5, 0.3, -0.2, 0.1], posture[-22:]])
    frames = model.forward(theta).frames
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    msg = FrameTransforms.FromString(transforms_message(frames, BONE_NAMES, 5_000_000_123))
    assert len(msg.transforms) == len(BONE_NAMES) == len(frames)
    for tf, T in zip(msg.transforms, frames):
        r = tf.rotation
        R = quat_to_matrix(np.array([r.w, r.x, r.y, r.z]))
        expect = T[:3, :3] * (np.array([-1.0, 1, 1]) if np.linalg.det(T[:3, :3]) < 0 else 1.0)
        assert np.allclose(R, expect, atol=1e-9)
        assert np.allclose([tf.translation.x, tf.translation.y, tf.translation.z], T[:3, 3])
        assert (tf.timestamp.seconds, tf.timestamp.nanos) == (5, 123)
        assert tf.parent_frame_id == "camera" and tf.child_frame_id.startswith("hand/")
    assert [tf.child_frame_id for tf in msg.transforms] == [f"hand/{n}" for n in BONE_NAMES]


def test_recorder_and_replay_input_errors_name_the_file_and_field(tmp_path, synthetic_frames, caplog):
    from mcap.writer import Writer

    from teleop.cli import main
    from teleop.mcap_schema import calibration_message, encode_raw_image, schema_of

    with pytest.raises(InputError, match="color_compression must be one of lz4, zstd, none, got 'gzip'"):
        RecorderConfig(color_compression="gzip")
    with pytest.raises(InputError, match=r"cannot write '.*no_such_dir/x.mcap'"):
        Recorder(tmp_path / "no_such_dir" / "x.mcap")
    # a recording without images: a frame source has nothing to give
    with Recorder(tmp_path / "status.mcap") as rec:
        rec.status(b"")
    with pytest.raises(InputError, match="holds no camera frames"):
        list(McapSource(tmp_path / "status.mcap"))
    # raw disparity without the disparity model in the 'camera' metadata
    fr = synthetic_frames[0]
    path = tmp_path / "nomodel.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        ids = {}
        for topic in ("/camera/disparity", "/camera/calibration"):
            name, data = schema_of(topic)
            ids[topic] = w.register_channel(topic, "protobuf", w.register_schema(name, "protobuf", data))
        w.add_message(ids["/camera/calibration"], 1, calibration_message(fr.intrinsics, 1).SerializeToString(), 1, 0)
        w.add_message(ids["/camera/disparity"], 1, encode_raw_image(fr.meta["raw"], "16UC1", 1), 1, 0)
        w.finish()
    with pytest.raises(InputError, match=r"nomodel.mcap: metadata 'camera' lacks 'disparity_ab'"):
        list(McapSource(path))
    # replay options that do not go together, or lack what they need
    for argv, message in ((["replay", str(path), "--retrack", "--republish"], "choose one"),
                          (["replay", str(path), "--republish"], "--republish needs --hand CONFIG"),
                          (["latency", str(tmp_path / "missing.mcap")], "missing.mcap: no such recording")):
        caplog.clear()
        assert main(argv) == 2
        assert message in caplog.text, (argv, caplog.text)


def test_live_view_alone_writes_no_file(tmp_path, synthetic_frames, monkeypatch):
    from teleop.recorder import LiveServer

    monkeypatch.setenv("TMPDIR", str(tmp_path))  # where a stray temporary recording would land
    with pytest.raises(InputError, match="a file to record to, a live server, or both"):
        Recorder(None)
    rec = Recorder(None, RecorderConfig(rollover_s=0.01), live=LiveServer(port=0))
    for fr in synthetic_frames[:4]:
        rec.frame(fr)
    st = rec.close()
    assert st.frames == 4 and st.files == [] and st.bytes == 0
    assert list(tmp_path.rglob("*.mcap")) == []


def test_a_recorder_whose_writer_died_closes_at_once_and_says_why(tmp_path, synthetic_frames, monkeypatch):
    """A full disk kills the writer thread; the pipeline goes on feeding frames until the queue is
    full. close() must not wait for ever (``teleop demo --record`` hung at exit and at Ctrl-C)."""
    import errno
    import time

    from teleop import recorder as recorder_mod

    def disk_full(self, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    rec = Recorder(tmp_path / "s.mcap", RecorderConfig(queue_items=4))
    monkeypatch.setattr(recorder_mod.Recorder, "_write_frame", disk_full)
    for _ in range(3):
        for fr in synthetic_frames:  # more frames than the queue holds
            rec.frame(fr, None, _command(fr.index), {"seq": fr.index})
    t = time.monotonic()
    with pytest.raises(InputError, match="No space left on device") as e:
        rec.close()
    assert time.monotonic() - t < 2.0
    assert "s.mcap" in str(e.value)
    assert sum(rec.stats.dropped.values()) >= len(synthetic_frames)  # reported, not waited on


def test_a_recorder_that_cannot_drain_in_time_is_left_behind(tmp_path, synthetic_frames, monkeypatch):
    import threading
    import time

    from teleop import recorder as recorder_mod

    release = threading.Event()

    def stuck(self, *a, **k):  # a writer stuck in I/O (a hung network disk)
        release.wait(10)

    rec = Recorder(tmp_path / "s.mcap", RecorderConfig(queue_items=4))
    monkeypatch.setattr(recorder_mod.Recorder, "_write_frame", stuck)
    for fr in synthetic_frames[:6]:
        rec.frame(fr, None, _command(fr.index), {"seq": fr.index})
    t = time.monotonic()
    with pytest.raises(InputError, match="did not finish within 0.5 s.*teleop recover"):
        rec.close(timeout_s=0.5)
    assert time.monotonic() - t < 1.5
    release.set()


def test_retrack_takes_the_sessions_schedule_from_the_recording(tmp_path, synthetic_frames, demo_recording):
    """``teleop replay --retrack`` runs the checks and the search again on the schedule the session
    recorded (its ``tracker`` metadata): a session recorded with the search again off (before it
    was on by default) is tracked again with it off; a recording without the metadata keeps the
    defaults; a malformed value names the file and the field."""
    from teleop.replay import SCHEDULE_FIELDS, _recorded_schedule
    from tracker.fit.tracker import TrackerConfig

    cfg = TrackerConfig()
    assert _recorded_schedule(demo_recording) == {f: getattr(cfg, f) for f in SCHEDULE_FIELDS}

    def recorded(name, md):
        with Recorder(tmp_path / name, RecorderConfig(), md) as rec:
            for fr in synthetic_frames[:2]:
                rec.frame(fr, None, _command(fr.index), {"source_t_ns": fr.index, "seq": fr.index})
        return tmp_path / name

    assert _recorded_schedule(recorded("old.mcap", {"tracker": {"rerace_every": 0, "verify_every": 10}})) == {
        "rerace_every": 0, "verify_every": 10}
    assert _recorded_schedule(recorded("none.mcap", {"session": {"test": True}})) == {}
    with pytest.raises(InputError, match=r"bad\.mcap: metadata 'tracker' field 'rerace_every' must be a number, got 'ten'"):
        _recorded_schedule(recorded("bad.mcap", {"tracker": {"rerace_every": "ten"}}))
