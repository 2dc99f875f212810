"""Benchmark: the MCAP recorder at 30 Hz (640x480 depth + colour, hand state, cloud, bone transforms,
command, timings), per compression:
the cost of the robot hand's /robot/transforms per frame, per shipped hand; CPU of the recorder thread as a fraction of one core, frames
dropped, file size per minute, first alone (paced frames, nothing else running) and then inside the
product (`teleop demo` with and without `--record`); then a replay as fast as possible of a
one-minute recording through the whole pipeline (camera-like reader process → tracker →
retargeter → Zenoh → robot bridge process).

Run: .venv/bin/python benchmarks/recorder.py [--seconds S] [--replay-seconds S]
Prints one JSON object per line.
"""
from __future__ import annotations

import sys
from pathlib import Path

# benchmarks/retarget.py would shadow the `retarget` package: keep this folder off the path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402


from teleop.latency import latency_run  # noqa: E402
from teleop.messages import JointCommand, joint_states  # noqa: E402
from teleop.recorder import Recorder, RecorderConfig  # noqa: E402
from tracker.sources.pacing import Pacer  # noqa: E402
from tracker.sources import open_source  # noqa: E402
from tracker.paths import REPO_ROOT  # noqa: E402
from tracker.stats import summary  # noqa: E402
from tracker.fit.tracker import HandTracker, TrackerConfig  # noqa: E402

HAND = REPO_ROOT / "configs" / "hands" / "default.yaml"


def _material(n: int):
    """n rendered frames with what the pipeline would have made of them."""
    frames = list(open_source(f"synthetic:frames={n},seed=5,motion=mixed"))
    tracker = HandTracker(config=TrackerConfig())
    out = []
    for fr in frames:
        hs = tracker.step(fr)
        cmd = JointCommand(seq=fr.index, source_t_ns=time.time_ns(), sent_t_ns=time.time_ns(), hand="default_hand")
        cmd.joints.CopyFrom(joint_states([f"j{i}" for i in range(16)], [0.1] * 16, time.time_ns()))
        out.append((fr, hs, cmd.SerializeToString(), tracker.last_points, tracker.model))
    return out


def overhead(material, compression: str, color: str, seconds: float, folder: Path) -> dict:
    path = folder / f"bench_{compression}.mcap"
    rec = Recorder(path, RecorderConfig(compression=compression, color_compression=color))
    pacer = Pacer(30.0)
    n = int(seconds * 30)
    t0 = time.monotonic()
    handoff_ms = []  # what the per-frame path pays: the enqueue (and the GIL hand-off to the woken thread)
    for i in range(n):
        fr, hs, cmd, pts, model = material[i % len(material)]
        pacer.wait()
        f = replace(fr, index=i, t_ns=i * 33_333_333, meta=dict(fr.meta))
        t = time.perf_counter()
        rec.frame(f, hs, cmd, {"source_t_ns": time.time_ns(), "track_ms": 4.0, "seq": i}, pts, model)
        handoff_ms.append((time.perf_counter() - t) * 1000)
    wall = time.monotonic() - t0
    st = rec.close()
    size = sum(Path(p).stat().st_size for p in st.files)
    path.unlink()
    return {"benchmark": "recorder", "compression": compression, "color_compression": color, "frames": n, "frames_written": st.frames,
            "dropped": sum(st.dropped.values()), "seconds": round(wall, 2),
            "cpu_ms_per_frame": round(st.cpu_s / max(st.frames, 1) * 1000, 3),
            "cpu_fraction_of_core": round(st.cpu_s / wall, 4),
            "mb_per_frame": round(size / max(st.frames, 1) / 1e6, 3),
            "gb_per_minute": round(size / max(st.frames, 1) * 1800 / 1e9, 3), "max_queue": st.max_queue,
            "handoff_ms": summary(handoff_ms, ("median", "p99"), digits=4)}


def replay_fast(seconds: float, folder: Path) -> dict:
    """A recording of ``seconds`` at 30 Hz (frames, hand states, commands), replayed --fast through
    the whole pipeline to a robot bridge process."""
    n = int(seconds * 30)
    path = folder / "replay.mcap"
    with Recorder(path, RecorderConfig()) as rec:
        for fr in open_source(f"synthetic:frames={n},seed=6,motion=mixed"):
            rec.frame(fr)
            while rec.queued > 30:  # do not outrun the recorder (it would drop)
                time.sleep(0.005)
    t0 = time.monotonic()
    r = latency_run(path, HAND, "hierarchical", rate=0.0)
    wall = time.monotonic() - t0
    size = path.stat().st_size
    path.unlink()
    return {"benchmark": "replay_fast", "recording_s": seconds, "frames": r["frames"],
            "pipeline_fps": r["rate_hz"], "wall_s_with_startup": round(wall, 1),
            "tracking_fraction": r["tracking_fraction"], "commands_received": r["commands_received"],
            "e2e_ms": r["e2e_ms"], "recording_mb": round(size / 1e6, 1)}


def in_pipeline(seconds: float, folder: Path) -> list[dict]:
    """The recorder inside the product: `teleop demo` (camera process, tracker, retargeter, Zenoh,
    robot bridge process) with and without `--record`, for the recorder's CPU per frame and what it
    costs the pipeline's latency."""
    import contextlib
    import io

    from teleop.cli import main as teleop

    out = []
    for record in (False, True):
        args = ["demo", "--seconds", str(seconds), "--json"]
        if record:
            args += ["--record", str(folder / "demo.mcap")]
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            teleop(args)
        d = json.loads(buf.getvalue().strip().splitlines()[-1])
        row = {"benchmark": "recorder_in_pipeline", "record": record, "frames": d["frames"], "fps": d["fps"],
               "e2e_ms": d["e2e_ms"], "stages_ms": d["stages_ms"]}
        if record:
            r = d["recording"]
            row.update(cpu_ms_per_frame=round(r["cpu_s"] / max(r["frames"], 1) * 1000, 3),
                       cpu_fraction_of_core_at_30hz=round(r["cpu_s"] / max(r["frames"], 1) * 30, 4),
                       frames_written=r["frames"], dropped=sum(r["dropped"].values()),
                       mb_per_frame=round(r["bytes"] / max(r["frames"], 1) / 1e6, 3))
            (folder / "demo.mcap").unlink()
        out.append(row)
    return out


def writer_gil_share(material, seconds: float, folder: Path) -> list[dict]:
    """Why the recorder uses the Python mcap writer: how fast a pure-Python thread runs while each
    writer compresses frames' images (1.0 = as fast as beside a sleeping thread). foxglove-sdk's Rust
    writer holds the GIL while it compresses; python-lz4 releases it."""
    import threading

    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions
    from mcap.writer import Writer

    from teleop.mcap_schema import compression_type, encode_raw_image, schema_of

    payloads = [(encode_raw_image(fr.meta["raw"], "16UC1", 0), encode_raw_image(fr.color, "rgb8", 0))
                for fr, *_ in material[:30]] * 3
    name, data = schema_of("/camera/color")

    def spin_rate(work) -> float:
        stop, count = threading.Event(), [0]

        def spin():
            while not stop.is_set():
                count[0] += 1

        th = threading.Thread(target=spin)
        th.start()
        t = time.perf_counter()
        work()
        dt = time.perf_counter() - t
        stop.set()
        th.join()
        return count[0] / dt

    def python_mcap():
        with open(folder / "gil_py.mcap", "wb") as f:
            w = Writer(f, compression=compression_type("lz4"))
            w.start()
            cid = w.register_channel("/img", "protobuf", w.register_schema(name, "protobuf", data))
            for i, (d, c) in enumerate(payloads):
                w.add_message(cid, i, d, i)
                w.add_message(cid, i, c, i)
                w.flush()
            w.finish()

    def rust_mcap():
        ctx = foxglove.Context()
        w = foxglove.open_mcap(str(folder / "gil_rs.mcap"), allow_overwrite=True, context=ctx,
                               writer_options=MCAPWriteOptions(compression=MCAPCompression.Lz4))
        ch = foxglove.Channel("/img", schema=foxglove.Schema(name=name, encoding="protobuf", data=data),
                              message_encoding="protobuf", context=ctx)
        for i, (d, c) in enumerate(payloads):
            ch.log(d, log_time=i + 1)
            ch.log(c, log_time=i + 1)
            w.flush()
        w.close()

    idle = spin_rate(lambda: time.sleep(seconds))
    return [{"benchmark": "writer_gil_share", "writer": label, "python_thread_speed": round(spin_rate(fn) / idle, 3)}
            for label, fn in (("mcap (python, lz4)", python_mcap), ("foxglove-sdk (rust, lz4)", rust_mcap))]


def robot_transforms_cost(frames: int = 3000) -> list[dict]:
    """What ``/robot/transforms`` costs the recorder's thread per frame, per shipped hand: the
    command decoded to q, Pinocchio forward kinematics and the FrameTransforms encoded
    (teleop.robot_transforms), over postures spread through each hand's joint ranges."""
    import numpy as np

    from teleop.robot_transforms import RobotTransforms

    rows = []
    for cfg in sorted((REPO_ROOT / "configs" / "hands").glob("*.yaml")):
        try:
            rt = RobotTransforms(cfg)
        except Exception as e:  # noqa: BLE001 - a hand whose URDF lies in ../shared, absent here
            rows.append({"benchmark": "robot_transforms", "hand": cfg.stem, "skipped": str(e)[:120]})
            continue
        r = rt.robot
        rng = np.random.default_rng(0)
        cmds = []
        for _ in range(64):
            cmd = JointCommand(seq=0, hand=r.name)
            cmd.joints.CopyFrom(joint_states(r.actuated, r.lower + rng.random(r.n) * (r.upper - r.lower), 0))
            cmds.append(cmd.SerializeToString())
        palm = np.eye(4)
        us, size = [], 0
        for i in range(frames):
            t = time.perf_counter()
            payload = rt.encode(rt.q_from_command(cmds[i % 64]), i * 33_333_333, palm)
            us.append((time.perf_counter() - t) * 1e6)
            size = len(payload)
        rows.append({"benchmark": "robot_transforms", "hand": r.name, "transforms": rt.transforms_per_message,
                     "bytes_per_frame": size, "us_per_frame": summary(us[100:], ("median", "p99"), digits=1),
                     "urdf_bytes": len(rt.description)})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="recording length per compression")
    ap.add_argument("--replay-seconds", type=float, default=60.0, help="length of the recording replayed --fast")
    ap.add_argument("--pipeline-seconds", type=float, default=20.0, help="length of the demo runs")
    ap.add_argument("--transforms-only", action="store_true", help="only the robot transforms' cost per frame")
    args = ap.parse_args()
    for row in robot_transforms_cost():
        print(json.dumps(row), flush=True)
    if args.transforms_only:
        return
    material = _material(60)
    with tempfile.TemporaryDirectory(prefix="recorder-bench-") as d:
        for row in writer_gil_share(material, 0.5, Path(d)):
            print(json.dumps(row), flush=True)
        for comp, color in (("lz4", "none"), ("lz4", "lz4"), ("zstd", "none"), ("zstd", "zstd"), ("none", "none")):
            print(json.dumps(overhead(material, comp, color, args.seconds, Path(d))), flush=True)
        for row in in_pipeline(args.pipeline_seconds, Path(d)):
            print(json.dumps(row), flush=True)
        print(json.dumps(replay_fast(args.replay_seconds, Path(d))), flush=True)


if __name__ == "__main__":
    main()
