"""The ``teleop`` command line. Every command has ``--help``."""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

from tracker.errors import InputError
from tracker.fit.evaluation import BENCHMARK_SPEC  # `teleop eval synthetic` alone

log = logging.getLogger("teleop")


def _progress():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    transient=False, disable=not sys.stderr.isatty())


def _print_result(obj: dict, as_json: bool) -> None:
    """A command's result: one JSON object, or one aligned line per field for a person."""
    if as_json:
        print(json.dumps(obj))
    else:
        for k, v in obj.items():
            print(f"{k:24s} {v}")


def _source_help() -> str:
    return ("frame source: a frames directory, 'synthetic[:frames=N,seed=S,motion=gestures|real|mixed,"
            "side=right|left,noise=1|0,exit_every=N,exit_frames=N,shape=render|default]' or "
            "'kinect[:frames=N,fakenect=DUMP_DIR,timeout=S]'")


# ----------------------------------------------------------------------------- render
def cmd_render(args) -> int:
    from tracker.sim.source import SyntheticSource
    from tracker.sources.frames_dir import write_frames_dir
    from tracker.preview import frame_preview, save_png
    from tracker.fit.segmentation import HandSegmenter

    src = SyntheticSource(frames=args.frames, seed=args.seed, motion=args.motion, side=args.side,
                          noise=not args.no_noise, exit_every=args.exit_every)
    out = Path(args.out)
    seg = HandSegmenter()
    previews = set(np.linspace(0, args.frames - 1, min(args.previews, args.frames)).astype(int).tolist())
    t0 = time.perf_counter()
    with _progress() as prog:
        task = prog.add_task("rendering", total=args.frames)

        def frames():
            for fr in src:
                if fr.index in previews:
                    s = seg(fr)
                    kp = fr.groundtruth.keypoints_m if fr.groundtruth.visible else None
                    save_png(out / "preview" / f"{fr.index:06d}.png", frame_preview(fr, s, kp))
                yield fr

        n = write_frames_dir(frames(), out, depth_scale=0.001, progress=lambda: prog.advance(task))
    dt = time.perf_counter() - t0
    log.info("wrote %d frames to %s in %.1f s (%.1f frames/s); previews in %s", n, out, dt, n / dt, out / "preview")
    print(json.dumps({"frames": n, "out": str(out), "seconds": round(dt, 2)}))
    return 0


# ----------------------------------------------------------------------------- frames info
def cmd_frames_info(args) -> int:
    from tracker.sources import open_source
    from tracker.preview import frame_preview, save_png
    from tracker.fit.segmentation import HandSegmenter

    kw = {"camera": args.camera} if args.camera else {}
    src = open_source(args.dir, **kw)
    seg = HandSegmenter()
    n = len(src) if hasattr(src, "__len__") else None
    stats = {"frames": 0, "hand_frames": 0, "hand_pixels": [], "depth_min": np.inf, "depth_max": 0.0,
             "valid_fraction": [], "with_color": 0, "with_groundtruth": 0, "no_hand": {}}
    res = None
    with _progress() as prog:
        task = prog.add_task("reading", total=n)
        for fr in src:
            v = fr.depth[fr.depth > 0]
            stats["frames"] += 1
            if v.size:
                stats["depth_min"] = min(stats["depth_min"], float(v.min()))
                stats["depth_max"] = max(stats["depth_max"], float(v.max()))
            stats["valid_fraction"].append(v.size / fr.depth.size)
            stats["with_color"] += fr.color is not None
            stats["with_groundtruth"] += fr.groundtruth is not None
            s = seg(fr)
            if s.status == "hand":
                stats["hand_frames"] += 1
                stats["hand_pixels"].append(s.pixel_count)
            else:
                stats["no_hand"][s.reason] = stats["no_hand"].get(s.reason, 0) + 1
            if args.preview and stats["frames"] == 1:
                save_png(args.preview, frame_preview(fr, s))
            res = fr.intrinsics
            prog.advance(task)
    hp = stats["hand_pixels"]
    out = {
        "path": args.dir, "frames": stats["frames"], "resolution": [res.width, res.height] if res else None,
        "depth_range_m": [round(stats["depth_min"], 4), round(stats["depth_max"], 4)] if stats["depth_max"] else None,
        "valid_depth_fraction": round(float(np.mean(stats["valid_fraction"])), 4) if stats["frames"] else 0.0,
        "frames_with_color": stats["with_color"], "frames_with_groundtruth": stats["with_groundtruth"],
        "hand_frames": stats["hand_frames"],
        "hand_pixels": {"mean": round(float(np.mean(hp)), 1), "min": int(min(hp)), "max": int(max(hp))} if hp else None,
        "no_hand_reasons": stats["no_hand"],
    }
    _print_result(out, args.json)
    return 0


def cmd_frames_fakenect(args) -> int:
    from tracker.sources import open_source
    from tracker.sources.kinect import write_fakenect_dump

    kw = {"camera": args.camera} if args.camera else {}
    src = open_source(args.source, **kw)
    n = write_fakenect_dump(src, args.out, tail_frames=args.tail)
    log.info("wrote a fakenect dump of %d frames to %s", n, args.out)
    print(json.dumps({"frames": n, "out": args.out}))
    return 0


# ----------------------------------------------------------------------------- mesh
def cmd_mesh(args) -> int:
    from tracker.model.hand_mesh import build_hand_mesh
    from tracker.model.hand_model import N_POSE, HandModel
    from tracker.model.postures import GESTURES

    model = HandModel(side=args.side)
    mesh = build_hand_mesh(model)
    pose = None
    if args.gesture:
        if args.gesture not in GESTURES:
            raise SystemExit(f"unknown gesture '{args.gesture}' (known: {', '.join(GESTURES)})")
        th = np.zeros(28)
        th[N_POSE:] = GESTURES[args.gesture]
        pose = model.forward(model.clamp(th))
    path = mesh.export(args.out, pose)
    tm = mesh.trimesh(pose)
    print(json.dumps({"out": str(path), "vertices": len(tm.vertices), "faces": len(tm.faces),
                      "watertight": bool(mesh.trimesh().is_watertight)}))
    return 0


# ----------------------------------------------------------------------------- track / eval


def _tracker_from_args(args):
    from tracker.errors import InputError
    from tracker.fit.tracker import HandTracker, TrackerConfig

    kw = {}
    if args.iterations is not None:
        kw["iterations"] = args.iterations
    modes = [m for m in ("full", "pc", "hierarchical") if getattr(args, m, False)]
    if len(modes) > 1:
        raise InputError(f"choose one of --full, --pc, --hierarchical (got {', '.join(modes)})")
    if modes:
        kw["mode"] = modes[0]
    if getattr(args, "synergies", None):
        kw["synergies"] = args.synergies
    if getattr(args, "pcs", None) is not None:
        kw["pcs"] = args.pcs
        kw.setdefault("mode", "pc")
    if getattr(args, "side", None):
        kw["side"] = args.side
    if getattr(args, "verify_every", None) is not None:
        kw["verify_every"] = args.verify_every
    return HandTracker(config=TrackerConfig(**kw))


def _open(args, spec: str):
    from tracker.sources import open_source

    kw = {"camera": args.camera} if getattr(args, "camera", None) else {}
    return open_source(spec, **kw)


def cmd_track(args) -> int:
    src = _open(args, args.source)
    tracker = _tracker_from_args(args)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    n = len(src) if hasattr(src, "__len__") else None
    counts: dict[str, int] = {}
    with open(out, "w") as fh, _progress() as prog:
        task = prog.add_task("tracking", total=n)
        for k, fr in enumerate(src):
            if args.frames is not None and k >= args.frames:
                break
            st = tracker.step(fr)
            counts[st.status] = counts.get(st.status, 0) + 1
            fh.write(json.dumps(st.to_json()) + "\n")
            if args.overlay and st.theta is not None and k % args.overlay_every == 0:
                from tracker.preview import model_overlay, save_png

                save_png(Path(args.overlay) / f"{fr.index:06d}.png", model_overlay(fr, tracker.model, st.theta))
            prog.advance(task)
    log.info("wrote %s: %s", out, counts)
    print(json.dumps({"out": str(out), "frames": sum(counts.values()), "status": counts}))
    return 0


def cmd_eval(args) -> int:
    from tracker.fit.evaluation import evaluate, recovery_frames, stage_times

    spec = BENCHMARK_SPEC if args.source == "synthetic" else args.source
    src = _open(args, spec)
    tracker = _tracker_from_args(args)
    n = len(src) if hasattr(src, "__len__") else None
    keep = {}
    with _progress() as prog:
        task = prog.add_task("evaluating", total=n)

        def on_frame(fr, st):
            prog.advance(task)
            if args.plot:
                keep[fr.index] = (fr, st)
                if len(keep) > 400:  # bound memory: keep every other frame of long runs
                    for k in list(keep)[:-400:2]:
                        keep.pop(k, None)

        summary, records, _ = evaluate(src, tracker, on_frame)
    if not any(r.keypoint_error_mm is not None for r in records):
        log.warning("%s has no ground truth: errors are null", args.source)
    summary["source"] = spec
    summary["stages_ms"] = stage_times(records)
    rec = recovery_frames(records)
    if rec:
        summary["recovery_frames"] = rec
    if args.plot:
        from .plots import plot_eval

        plot_eval(records, keep, args.plot, title=spec)
        log.info("plot written to %s", args.plot)
    _print_result(summary, args.json)
    return 0


# ----------------------------------------------------------------------------- synergies
DEFAULT_SYNERGIES_COMMAND = "teleop synergies fit corpus --out tracker/data/synergies_default.npz"


def _postures_from(data: str):
    from tracker.model.posture_corpus import CORPUS_NAME, grasp_corpus
    from tracker.fit.synergies import load_postures

    if data == "corpus":
        return grasp_corpus(), {"data": f"corpus:{CORPUS_NAME}", "seed": 0}
    X, info = load_postures(data)
    return X, {"data": info.pop("source"), **info}


def cmd_synergies_fit(args) -> int:
    from tracker.fit.synergies import SynergyBasis, data_digest

    X, prov = _postures_from(args.data)
    prov.update(digest=data_digest(X), command=f"teleop synergies fit {args.data} --out {args.out}")
    basis = SynergyBasis.fit(X, pcs=args.pcs, variance=args.variance, provenance=prov)
    basis.save(args.out)
    cum = np.cumsum(basis.explained_variance_ratio)
    summary = {"out": args.out, "samples": len(X), "pcs": basis.pcs,
               "cumulative_variance": {str(k): round(float(cum[k - 1]), 4) for k in (1, 2, 3, 6, 10)},
               "reconstruction_rms_deg": round(float(np.degrees(basis.reconstruction_error(X).mean())), 3)}
    if args.plot:
        from .plots import plot_synergies

        summary["plots"] = [str(p) for p in plot_synergies(basis, X, args.plot)]
    _print_result(summary, args.json)
    return 0


def cmd_synergies_compare(args) -> int:
    from tracker.fit.synergies import SynergyBasis, principal_angles

    a, b = SynergyBasis.load(args.a), SynergyBasis.load(args.b)
    k = args.pcs or min(a.pcs, b.pcs)
    out = {"a": args.a, "b": args.b, "pcs": k,
           "cumulative_variance_a": [round(float(x), 4) for x in np.cumsum(a.explained_variance_ratio)[:k]],
           "cumulative_variance_b": [round(float(x), 4) for x in np.cumsum(b.explained_variance_ratio)[:k]],
           "principal_angles_deg": [round(float(x), 2) for x in principal_angles(a, b, k)]}
    _print_result(out, args.json)
    return 0


# ----------------------------------------------------------------------------- robot hands
HANDS_DIR = Path(__file__).resolve().parents[1] / "configs" / "hands"


def cmd_hands_list(args) -> int:
    from retarget.robot_hand import RobotHand, RobotHandConfig

    rows = []
    for p in sorted(HANDS_DIR.glob("*.yaml")):
        try:
            cfg = RobotHandConfig.load(p)
            h = RobotHand(cfg)
            rows.append({"config": str(p.relative_to(HANDS_DIR.parents[1])), "name": cfg.name, "joints": len(h.joint_names),
                         "actuated": h.n, "mimic": len(h.mimic), "fingers": h.finger_names, "ok": True})
        except InputError as e:
            rows.append({"config": str(p.relative_to(HANDS_DIR.parents[1])), "ok": False, "error": str(e)})
    if args.json:
        print(json.dumps(rows))
    else:
        for r in rows:
            print(f"{r['config']:36s} " + (f"{r['name']:16s} {r['actuated']:2d} actuated, {r['mimic']} mimic, "
                                            f"fingers {', '.join(r['fingers'])}" if r["ok"] else f"ERROR {r['error']}"))
    return 0


def cmd_hands_check(args) -> int:
    from retarget.retargeter import Retargeter

    rt = Retargeter(args.config, method="synergy", cache=not args.no_cache)
    h = rt.robot
    out = {"config": args.config, "name": h.name, "urdf": str(h.config.urdf), "joints": h.joint_names,
           "actuated": h.actuated,
           "mimic": {j: {"joint": s, "multiplier": m, "offset": o} for j, (s, m, o) in h.mimic.items()},
           "limits": {j: [round(float(lo), 4), round(float(hi), 4)] for j, lo, hi in zip(h.actuated, h.lower, h.upper)},
           "fingers": {f: {"tip_frame": h.config.fingers[f][0], "human": h.config.fingers[f][1]} for f in h.finger_names},
           "scale": round(rt.targets.scale, 4),
           "robot_synergies_explained_variance": [round(float(x), 4) for x in rt.map.explained_variance[:6]],
           "synergy_map_fingertip_error_mm": round(rt.map.fingertip_error_mm, 2),
           "filter_lag_ms": round(rt.lag_ms, 1)}
    _print_result(out, args.json)
    return 0


def cmd_retarget(args) -> int:
    from retarget.retargeter import Retargeter

    rt = Retargeter(args.hand, method=args.method, refine=args.refine, cutoff_hz=args.cutoff)
    src = Path(args.file)
    if not src.is_file():
        raise InputError(f"hand-state file not found: {src}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    n, held = 0, 0
    with open(src) as fin, open(out, "w") as fout:
        for lineno, line in enumerate(fin, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                theta = None if rec.get("theta") is None or rec.get("status") == "lost" else np.asarray(rec["theta"], float)
                t_ns = int(rec.get("t_ns", 0))
            except (ValueError, TypeError) as e:
                raise InputError(f"{src}:{lineno}: not a hand-state record ({e})") from e
            if theta is not None and theta.shape != (28,):
                raise InputError(f"{src}:{lineno}: field 'theta' must hold 28 numbers")
            r = rt.step(theta, None, t_ns / 1e9)
            held += r.status == "held"
            fout.write(json.dumps({"frame": rec.get("frame", n), "t_ns": t_ns, "status": r.status,
                                   "joint_names": rt.robot.actuated, "q": np.round(r.q, 6).tolist(),
                                   "alpha_r": None if r.alpha_r is None else np.round(r.alpha_r, 6).tolist(),
                                   "reason": r.reason, "us": round(r.us, 1)}) + "\n")
            n += 1
    print(json.dumps({"out": str(out), "frames": n, "held": held, "hand": rt.robot.name, "filter_lag_ms": round(rt.lag_ms, 1)}))
    return 0


# ----------------------------------------------------------------------------- robot bridge
def _bus_from_args(args):
    from .bus import BusConfig

    bus = BusConfig.load(args.bus) if getattr(args, "bus", None) else BusConfig()
    if getattr(args, "listen", None):
        bus.listen = list(args.listen)
    if getattr(args, "connect", None):
        bus.connect = list(args.connect)
    if getattr(args, "session", None):
        bus.session = args.session
    return bus


def cmd_robot(args) -> int:
    import signal
    import threading

    from .robot_bridge import RobotBridge

    bus = _bus_from_args(args)
    if not bus.listen and not bus.connect:
        bus.listen = ["tcp/127.0.0.1:7447"]
    bridge = RobotBridge(args.hand, bus, timeout_ms=args.timeout_ms, safe=args.safe)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    bridge.run(stop, seconds=args.seconds, parent_pid=os.getppid() if args.exit_with_parent else None)
    print(json.dumps(bridge.info()))
    return 0


# ----------------------------------------------------------------------------- demo
def _open_recorder(args, tracker, retargeter):
    """The session recorder of ``--record FILE`` (and ``--foxglove``), with the session's metadata."""
    if not getattr(args, "record", None) and not getattr(args, "foxglove", False):
        return None
    import hashlib
    from dataclasses import asdict

    from .recorder import LiveServer, Recorder, RecorderConfig, session_metadata

    live = LiveServer(port=args.foxglove_port) if args.foxglove else None
    cfg = RecorderConfig(compression=args.compression, color_compression=args.color_compression,
                         rollover_mb=args.rollover_mb, rollover_s=args.rollover_s)
    robot = retargeter.robot
    hand_cfg = Path(args.hand)
    urdf = Path(robot.config.urdf)
    md = {"session": session_metadata(),
          "tracker": {k: (v if isinstance(v, (int, float, str, bool, type(None), list, tuple)) else str(v))
                      for k, v in asdict(tracker.config).items()},
          "robot_hand": {"name": robot.name, "config": str(hand_cfg), "config_yaml": hand_cfg.read_text(),
                         "urdf": str(urdf), "urdf_sha256": hashlib.sha256(urdf.read_bytes()).hexdigest(),
                         "joints": list(robot.actuated), "filter_lag_ms": retargeter.lag_ms}}
    if tracker.basis is not None:
        b = tracker.basis
        md["synergies"] = {"pcs": int(b.pcs), "eigenvalues": [float(x) for x in b.eigenvalues],
                           "provenance": b.provenance, "file": str(tracker.config.synergies or "default")}
    if args.record:
        log.info("recording to %s", args.record)
    return Recorder(args.record or None, cfg, md, live)  # no --record: the live view only, no file


def _run_teleop(args, source_spec: str, in_process_source: bool) -> int:
    """The pipeline with a robot bridge process on loopback: shared by `teleop demo` and `teleop run`."""
    import signal
    import threading

    from retarget.retargeter import Retargeter
    from tracker.sources.pacing import Pacer
    from tracker.sources.process import SourceProcess
    from tracker.sources import open_source
    from tracker.fit.tracker import HandTracker, TrackerConfig

    from .bus import BusConfig
    from .command_sender import CommandSender
    from .pipeline import BridgeProcess, await_delivery, delivery, run_pipeline, wait_for_robot

    bus = _bus_from_args(args) if getattr(args, "bus", None) else BusConfig(session=f"demo{os.getpid()}")
    external = bool(getattr(args, "no_bridge", False))
    if external and not bus.connect and not bus.listen:
        raise InputError("--no-bridge needs a bus config (--bus FILE) that connects to the robot's bridge")
    cpu_latency = _cpu_latency(args)  # checked before anything starts; released with the bridge below
    bridge = None if external else BridgeProcess(args.hand, bus)
    stop = threading.Event()
    old = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        tracker = HandTracker(config=TrackerConfig(mode=getattr(args, "mode", None) or "hierarchical",
                                                   defer_verify=True))
        retargeter = Retargeter(args.hand)
        sender = CommandSender(bus if bridge is None else bridge.client_bus(bus), retargeter.robot.name,
                               retargeter.robot.actuated, name="pipeline", ros2_topic=getattr(args, "ros2_topic", None),
                               ros2_domain=getattr(args, "ros2_domain", 0))
        wait_for_robot(sender, bridge)
        frames = SourceProcess(source_spec) if in_process_source is False else open_source(source_spec)
        pacer = Pacer(0 if getattr(args, "fast", False) else args.rate)
        recorder = _open_recorder(args, tracker, retargeter)
        n_total = None if not args.seconds else int(args.seconds * args.rate)
        with _progress() as prog:
            task = prog.add_task("teleop", total=n_total)

            def on_frame(fr, hs, rr, st):
                robot = sender.status
                lat = f"{robot.last_latency_ms:5.1f} ms" if robot is not None else "   -    "
                state = robot.state if robot is not None else "?"
                prog.update(task, advance=1, description=f"{hs.status:8s} robot {state:5s} e2e {lat} "
                                                         f"{st.fps():4.1f} fps")

            try:
                stats = run_pipeline(frames, tracker, retargeter, sender, pacer, args.seconds, on_frame, stop,
                                     recorder)
            except BaseException:
                if recorder is not None:
                    recorder.close()  # what was recorded so far stays readable
                raise
        info = await_delivery(sender, stats.commands_sent)
        if recorder is not None:
            recorder.add_metadata("robot_info", info)
            rec_stats = recorder.close()
        sender.close()
    finally:
        signal.signal(signal.SIGINT, old)
        if bridge is not None:
            bridge.stop()
        cpu_latency.release()
    lat = info.get("latency_ms", {})
    summary = {"frames": stats.frames, "fps": round(stats.fps(), 1),
               "tracking_fraction": stats.tracking_fraction(), **delivery(stats.commands_sent, info),
               "e2e_ms": {"p50": lat.get("p50"), "p99": lat.get("p99")}, "stages_ms": stats.stages(),
               "robot": retargeter.robot.name, "filter_lag_ms": round(retargeter.lag_ms, 1),
               "cpu_latency": cpu_latency.to_json()}
    if recorder is not None:
        summary["recording"] = rec_stats.to_json()
    _print_result(summary, args.json)
    return 0


def cmd_demo(args) -> int:
    """The main job: synthetic Kinect frames at 30 Hz (a camera process) → tracker (hierarchical) →
    retargeter (the default hand) → Zenoh on loopback → a robot bridge process; a live status line
    and a closing summary; Ctrl-C stops both."""
    n = int(args.seconds * args.rate) + 5 if args.seconds else 100000
    spec = f"synthetic:frames={n},seed={args.seed},motion=mixed,exit_every=300"
    return _run_teleop(args, spec, in_process_source=False)


def cmd_run(args) -> int:
    """Any frame source through the pipeline to a robot bridge."""
    return _run_teleop(args, args.source, in_process_source=True)


# ----------------------------------------------------------------------------- recordings
def cmd_mcap_info(args) -> int:
    """Topics, counts, duration and rates of a recording."""
    from .mcap_read import recording_info

    info = recording_info(args.file)
    if args.json:
        print(json.dumps(info))
        return 0 if info["complete"] else 3
    print(f"{', '.join(info['files'])}: {info['bytes'] / 1e6:.1f} MB, {info['messages']} messages in "
          f"{info['chunks']} chunks, {info['duration_s']:.2f} s")
    for topic, d in info["topics"].items():
        rate = f"{d['rate_hz']:7.2f} Hz" if d["rate_hz"] else "       - "
        print(f"  {topic:24s} {d['schema']:28s} {d['count']:7d} {rate}")
    print(f"  metadata: {', '.join(info['metadata']) or '-'}")
    for prob in info["problems"]:
        print(f"  problem: {prob}")
    return 0 if info["complete"] else 3


def cmd_recover(args) -> int:
    """Every complete chunk of a crashed recording into a finished file."""
    from .mcap_read import recover

    rep = recover(args.file, args.out, args.compression)
    out = {"out": args.out, "messages": rep.messages, "chunks": rep.chunks, "topics": rep.counts,
           "was_complete": rep.complete, "problem": rep.problem}
    _print_result(out, args.json)
    return 0


def cmd_replay(args) -> int:
    """A recording played at its timing: to Foxglove, through the current tracker, or to a robot."""
    from .replay import play, republish, retrack

    if args.retrack and args.republish:
        raise InputError("--retrack and --republish are separate replays; choose one")
    rate = 0.0 if args.fast else args.rate
    with _progress() as prog:
        task = prog.add_task("replay", total=None)

        def tick():
            prog.update(task, advance=1)

        if args.retrack:
            out = retrack(args.file, args.mode or "hierarchical", args.hand, rate, args.frames, tick)
        elif args.republish:
            bus = _bus_from_args(args) if args.bus else None
            if bus is None and not args.hand:
                raise InputError("--republish needs --hand CONFIG (a bridge is started) or --bus FILE")
            out = republish(args.file, args.hand, bus, rate, tick)
        else:
            live = None
            if args.foxglove:
                from .recorder import LiveServer

                live = LiveServer(port=args.foxglove_port)
            try:
                out = play(args.file, rate, live, tick)
            finally:
                if live is not None:
                    live.close()
    _print_result(out, args.json)
    return 0


def cmd_latency(args) -> int:
    """Latency test on a recording: replayed through the whole pipeline to a robot bridge process."""
    from .latency import latency_test

    from .mcap_read import check_mcap

    check_mcap(args.file)
    if args.stall_check < 0:
        raise InputError(f"--stall-check must be >= 0 s (0: skip it), got {args.stall_check:g}")
    modes = ("hierarchical", "pc", "full") if args.compare else (args.mode or "hierarchical",)
    with _progress() as prog:
        task = prog.add_task("latency", total=None)
        with _cpu_latency(args) as cpu_latency:
            stalls = None
            if args.stall_check > 0:
                from .realtime import machine_stalls

                prog.update(task, description=f"machine check ({args.stall_check:g} s)")
                stalls = machine_stalls(args.stall_check)
                prog.update(task, description="latency")
            out = latency_test(args.file, args.hand, modes, 0.0 if args.fast else args.rate, args.frames, args.plot,
                               lambda: prog.update(task, advance=1))
    out["cpu_latency"] = cpu_latency.to_json()
    if stalls is not None:
        out["machine_stalls"] = stalls
    if args.plot:
        out["plot"] = args.plot
    _print_result(out, args.json)
    return 0


# ----------------------------------------------------------------------------- parser
def _add_tracker_args(p: argparse.ArgumentParser) -> None:
    """The options every tracking command shares."""
    p.add_argument("--camera", help="camera YAML for folders without camera.yaml")
    p.add_argument("--iterations", type=int, help="DLS iterations per frame (default 4)")
    p.add_argument("--full", action="store_true", help="track in the full 28-DoF space")
    p.add_argument("--pc", action="store_true", help="track in (6 + l)-DoF PC space (paper eq. 11)")
    p.add_argument("--hierarchical", action="store_true",
                   help="PC space, then full DoF under a synergy prior (the default)")
    p.add_argument("--synergies", help="synergy basis file (default: the shipped tracker/data/synergies_default.npz)")
    p.add_argument("--pcs", type=int, help="number of PCs l (alone: implies --pc)")
    p.add_argument("--side", choices=("right", "left"), help="the tracked hand (default right)")
    p.add_argument("--verify-every", type=int, help="frames between whole-frame checks of the estimate "
                   "(default 10; 1 for recordings whose frames lie far apart in time)")


def _add_ros2_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ros2-topic", metavar="TOPIC",
                   help="also publish the commands as ROS 2 sensor_msgs/JointState on TOPIC, as rmw_zenoh does "
                        "(a ROS 2 driver reaches it through the bus config's router or endpoints)")
    p.add_argument("--ros2-domain", type=int, default=0, help="ROS_DOMAIN_ID for --ros2-topic")


def _add_record_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--record", metavar="FILE.mcap", help="record the session to an MCAP file (Foxglove schemas)")
    p.add_argument("--compression", choices=("lz4", "zstd", "none"), default="lz4",
                   help="chunk compression of the recording (default lz4: least CPU; zstd: smaller)")
    p.add_argument("--color-compression", choices=("lz4", "zstd", "none"), default="none",
                   help="compression of the colour images' own chunks (default none: colour gains little)")
    p.add_argument("--rollover-mb", type=float, default=0.0, help="continue in FILE_001.mcap, ... after this many MB")
    p.add_argument("--rollover-s", type=float, default=0.0, help="continue in a new file after this many seconds")
    p.add_argument("--foxglove", action="store_true",
                   help="serve the recorded channels live over the Foxglove WebSocket protocol on loopback")
    p.add_argument("--foxglove-port", type=int, default=8765, help="port of the live Foxglove server (0: any)")


def _add_cpu_latency_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cpu-latency-us", type=int, default=0, metavar="US",
                   help="while running, hold a PM QoS request (/dev/cpu_dma_latency) for CPU wake-up latency of at "
                        "most US µs (default 0: idle CPUs poll instead of sleeping; frames start on a warm CPU)")
    p.add_argument("--no-cpu-latency", action="store_true",
                   help="leave the CPUs' idle states alone (less power, slower frames after idle)")


def _cpu_latency(args):
    from .realtime import request_cpu_latency

    if args.cpu_latency_us < 0:
        raise InputError(f"--cpu-latency-us must be >= 0 µs, got {args.cpu_latency_us}")
    return request_cpu_latency(None if args.no_cpu_latency else args.cpu_latency_us)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleop", description="Kinect → synergy hand tracker → robot hand teleoperation.")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("render", help="render a synthetic Kinect session to a frames directory",
                       description="Render synthetic Kinect v1 frames (depth + registered colour + ground truth) "
                                   "to a frames directory, with PNG previews in DIR/preview.")
    r.add_argument("--frames", type=int, default=300, help="number of frames (30 Hz)")
    r.add_argument("--out", required=True, help="output frames directory")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--motion", choices=("gestures", "real", "mixed"), default="mixed")
    r.add_argument("--side", choices=("right", "left"), default="right")
    r.add_argument("--no-noise", action="store_true", help="switch the Kinect sensor model off")
    r.add_argument("--exit-every", type=int, default=0, help="the hand leaves the view every N frames")
    r.add_argument("--previews", type=int, default=5, help="how many preview PNGs to write")
    r.set_defaults(func=cmd_render)

    f = sub.add_parser("frames", help="inspect and convert frame recordings",
                       description="Inspect frames directories and convert frame sources.")
    fsub = f.add_subparsers(dest="frames_command", required=True, metavar="SUBCOMMAND")
    fi = fsub.add_parser("info", help="counts, resolution, depth range, hand pixels",
                         description="Print frame count, resolution, depth range and hand pixel count of a source.")
    fi.add_argument("dir", help=_source_help())
    fi.add_argument("--camera", help="camera YAML for folders without camera.yaml (e.g. configs/cameras/sr305.yaml)")
    fi.add_argument("--json", action="store_true", help="print one JSON object")
    fi.add_argument("--preview", help="write a PNG preview of the first frame and its segmentation")
    fi.set_defaults(func=cmd_frames_info)
    fk = fsub.add_parser("fakenect", help="write a fakenect dump directory (Kinect replay) from a source",
                         description="Convert any frame source into a dump directory that Debian's fakenect "
                                     "library replays through libfreenect.")
    fk.add_argument("source", help=_source_help())
    fk.add_argument("--out", required=True)
    fk.add_argument("--camera", help="camera YAML for folders without camera.yaml")
    fk.add_argument("--tail", type=int, default=3, help="repeat the last frame this often (readers read ahead)")
    fk.set_defaults(func=cmd_frames_fakenect)

    m = sub.add_parser("mesh", help="export the hand surface mesh (OBJ, GLB, PLY, STL)",
                       description="Export the procedural hand mesh at rest or in a named gesture.")
    m.add_argument("--out", required=True, help="file name; the extension chooses the format")
    m.add_argument("--gesture", help="pose the mesh in a named gesture (e.g. fist, pinch, point)")
    m.add_argument("--side", choices=("right", "left"), default="right")
    m.set_defaults(func=cmd_mesh)

    t = sub.add_parser("track", help="track the hand in a frame source, write hand states (JSON lines)",
                       description="Run the tracker over a source and write one hand-state JSON object per frame "
                                   "(the DESIGN.md hand-state contract).")
    t.add_argument("source", help=_source_help())
    t.add_argument("--out", required=True, help="output .jsonl file")
    t.add_argument("--frames", type=int, help="stop after N frames")
    _add_tracker_args(t)
    t.add_argument("--overlay", help="folder for PNGs of the fitted model over the depth image")
    t.add_argument("--overlay-every", type=int, default=10, help="one overlay every N frames")
    t.set_defaults(func=cmd_track)

    e = sub.add_parser("eval", help="tracking accuracy and speed against ground truth",
                       description="Run the tracker over a source with ground truth and report keypoint, fingertip "
                                   "and joint-angle errors, tracking fraction and speed. 'synthetic' alone is the "
                                   f"seeded synthetic Kinect benchmark ({BENCHMARK_SPEC}).")
    e.add_argument("source", help=_source_help() + "; 'synthetic' alone: the benchmark")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--plot", help="PNG: error over time and a keypoint overlay on one frame")
    _add_tracker_args(e)
    e.set_defaults(func=cmd_eval)

    sy = sub.add_parser("synergies", help="fit, compare and inspect hand synergy bases (PCA of postures)",
                        description="Hand synergies: PCA of postures (paper section V).")
    ssub = sy.add_subparsers(dest="synergies_command", required=True, metavar="SUBCOMMAND")
    sf = ssub.add_parser("fit", help="fit a synergy basis to posture data",
                         description="Fit a basis to posture data: 'corpus' (the project's grasp taxonomy), an "
                                     "(N, 22) joint-angle .npy/.csv, or an (N, 21, 3) keypoint .npy (fitted by IK). "
                                     f"The shipped default: {DEFAULT_SYNERGIES_COMMAND}")
    sf.add_argument("data", help="'corpus' or a posture file")
    sf.add_argument("--out", required=True, help="basis file (.npz)")
    g = sf.add_mutually_exclusive_group()
    g.add_argument("--pcs", type=int, help="number of PCs l (default 6)")
    g.add_argument("--variance", type=float, help="choose l to explain this fraction of the variance")
    sf.add_argument("--plot", help="PNG prefix: PREFIX_variance.png, PREFIX_reconstruction.png, PREFIX_pcs.png")
    sf.add_argument("--json", action="store_true", help="print one JSON object")
    sf.set_defaults(func=cmd_synergies_fit)
    sc = ssub.add_parser("compare", help="explained variance and principal angles of two bases",
                         description="Compare two synergy bases: explained variance and principal angles.")
    sc.add_argument("a")
    sc.add_argument("b")
    sc.add_argument("--pcs", type=int, help="subspace size (default: the smaller l)")
    sc.add_argument("--json", action="store_true")
    sc.set_defaults(func=cmd_synergies_compare)

    hs = sub.add_parser("hands", help="robot hands configured by YAML (configs/hands)",
                        description="List and check robot hand configs (one YAML file per hand).")
    hsub = hs.add_subparsers(dest="hands_command", required=True, metavar="SUBCOMMAND")
    hl = hsub.add_parser("list", help="the hand configs in configs/hands", description="List configs/hands/*.yaml.")
    hl.add_argument("--json", action="store_true")
    hl.set_defaults(func=cmd_hands_list)
    hc = hsub.add_parser("check", help="joints, limits, fingertips, mimic joints, synergies, mapping error",
                         description="Load a hand config and report its joints, limits, fingertips, mimic joints, the "
                                     "robot synergy basis' explained variance and the mapping's fingertip error.")
    hc.add_argument("config")
    hc.add_argument("--json", action="store_true")
    hc.add_argument("--no-cache", action="store_true", help="refit the synergy map instead of using the cache")
    hc.set_defaults(func=cmd_hands_check)
    rt = sub.add_parser("retarget", help="tracker hand states (JSON lines) to robot joint commands",
                        description="Retarget `teleop track` output to a robot hand: one JSON object per frame with the "
                                    "actuated joint names and positions.")
    rt.add_argument("file", help="hand states (.jsonl) from `teleop track`")
    rt.add_argument("--hand", default=str(HANDS_DIR / "default.yaml"), help="robot hand config (YAML)")
    rt.add_argument("--out", required=True, help="output .jsonl")
    rt.add_argument("--method", choices=("synergy", "ik"), default="synergy")
    rt.add_argument("--refine", type=int, help="fingertip IK iterations after the synergy map (default: the hand config's)")
    rt.add_argument("--cutoff", type=float, default=8.0, help="low-pass cutoff in Hz (0: off)")
    rt.set_defaults(func=cmd_retarget)

    rb = sub.add_parser("robot", help="the robot-side bridge: validate commands, watchdog, drive the robot",
                        description="Run the robot bridge for one hand: receives joint commands over Zenoh, validates "
                                    "each, drives a simulated servo, reports status, goes stale on silence or when the "
                                    "sender is gone.")
    rb.add_argument("--hand", default=str(HANDS_DIR / "default.yaml"), help="robot hand config (YAML)")
    rb.add_argument("--bus", help="bus config (YAML: mode, listen, connect, prefix, session, tls)")
    rb.add_argument("--listen", action="append", help="endpoint to listen on (default tcp/127.0.0.1:7447)")
    rb.add_argument("--connect", action="append", help="endpoint to connect to")
    rb.add_argument("--session", help="teleop session name (key prefix)")
    rb.add_argument("--timeout-ms", type=float, default=200.0, help="watchdog timeout")
    rb.add_argument("--safe", choices=("hold", "safe"), default="hold", help="when stale: hold, or move to the safe posture")
    rb.add_argument("--seconds", type=float, default=0.0, help="stop after S seconds (0: until Ctrl-C)")
    rb.add_argument("--exit-with-parent", action="store_true", help="stop when the starting process dies")
    rb.set_defaults(func=cmd_robot)

    d = sub.add_parser("demo", help="the main job: synthetic Kinect → tracker → robot hand over Zenoh",
                       description="Synthetic Kinect frames at 30 Hz → tracker (hierarchical) → retargeter (default "
                                   "hand) → Zenoh on loopback → a robot bridge it starts as a second process; a live "
                                   "status line and a closing summary. Ctrl-C stops both.")
    d.add_argument("--seconds", type=float, default=20.0, help="session length (0: until Ctrl-C)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--rate", type=float, default=30.0, help="frame rate, Hz")
    d.add_argument("--fast", action="store_true", help="as fast as possible instead of the frame rate")
    d.add_argument("--hand", default=str(HANDS_DIR / "default.yaml"), help="robot hand config (YAML)")
    d.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    _add_record_args(d)
    _add_ros2_args(d)
    _add_cpu_latency_args(d)
    d.set_defaults(func=cmd_demo)

    r = sub.add_parser("run", help="a frame source → tracker → retargeter → robot bridge over Zenoh",
                       description="Run the pipeline on any source, with a robot bridge process on loopback.")
    r.add_argument("--source", required=True, help=_source_help())
    r.add_argument("--hand", default=str(HANDS_DIR / "default.yaml"), help="robot hand config (YAML)")
    r.add_argument("--seconds", type=float, default=0.0, help="stop after S seconds (0: the whole source)")
    r.add_argument("--rate", type=float, default=30.0, help="frame rate, Hz (0: as fast as possible)")
    r.add_argument("--mode", choices=("full", "pc", "hierarchical"), help="tracking space (default hierarchical)")
    r.add_argument("--bus", help="bus config (YAML)")
    r.add_argument("--no-bridge", action="store_true",
                   help="do not start a bridge: send to the one the bus config connects to (another machine)")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    _add_record_args(r)
    _add_ros2_args(r)
    _add_cpu_latency_args(r)
    r.set_defaults(func=cmd_run)

    mc = sub.add_parser("mcap", help="inspect session recordings (MCAP)", description="Inspect MCAP recordings.")
    msub = mc.add_subparsers(dest="mcap_command", required=True, metavar="SUBCOMMAND")
    mi = msub.add_parser("info", help="topics, counts, duration, rates",
                         description="Topics, schemas, message counts, duration and rates of a recording and "
                                     "the files it rolled over into. Exit status 3 when the file is incomplete.")
    mi.add_argument("file", help="recording (.mcap)")
    mi.add_argument("--json", action="store_true", help="print one JSON object")
    mi.set_defaults(func=cmd_mcap_info)

    rc = sub.add_parser("recover", help="rescue a crashed recording's complete chunks",
                        description="Read a recording whose writer was killed (no summary, maybe a torn last "
                                    "chunk) and write every complete chunk into a finished file.")
    rc.add_argument("file", help="the damaged recording")
    rc.add_argument("--out", required=True, help="the recovered file to write")
    rc.add_argument("--compression", choices=("lz4", "zstd", "none"), default="lz4")
    rc.add_argument("--json", action="store_true", help="print one JSON object")
    rc.set_defaults(func=cmd_recover)

    rp = sub.add_parser("replay", help="play a recording: to Foxglove, through the tracker, or to a robot",
                        description="Play a recording at its original timing (--rate X: X times faster, --fast: as "
                                    "fast as possible). Plain: every message, to a live Foxglove server with "
                                    "--foxglove. --retrack: the recorded frames through the current tracker and "
                                    "retargeter, compared with what was recorded. --republish: the recorded "
                                    "commands to a robot bridge over Zenoh.")
    rp.add_argument("file", help="recording (.mcap)")
    rp.add_argument("--rate", type=float, default=1.0, help="speed factor against the recorded timing")
    rp.add_argument("--fast", action="store_true", help="as fast as possible")
    rp.add_argument("--retrack", action="store_true", help="run the frames through the current tracker")
    rp.add_argument("--mode", choices=("full", "pc", "hierarchical"), help="tracking space for --retrack")
    rp.add_argument("--hand", help="robot hand config: retarget with --retrack, start a bridge with --republish")
    rp.add_argument("--republish", action="store_true", help="send the recorded commands to a robot bridge")
    rp.add_argument("--bus", help="bus config (YAML) of an external robot bridge for --republish")
    rp.add_argument("--frames", type=int, help="only the first N frames (--retrack)")
    rp.add_argument("--foxglove", action="store_true", help="serve the replay over the Foxglove WebSocket protocol")
    rp.add_argument("--foxglove-port", type=int, default=8765)
    rp.add_argument("--json", action="store_true", help="print one JSON object")
    rp.set_defaults(func=cmd_replay)

    la = sub.add_parser("latency", help="latency test on a recording (per stage and end to end)",
                        description="Replay a recording's frames through tracker → retargeter → Zenoh → a robot "
                                    "bridge process at the recorded timing; report p50/p95/p99/max per stage and end "
                                    "to end next to the latencies recorded live.")
    la.add_argument("file", help="recording (.mcap)")
    la.add_argument("--hand", default=str(HANDS_DIR / "default.yaml"), help="robot hand config (YAML)")
    la.add_argument("--rate", type=float, default=1.0, help="speed factor against the recorded timing")
    la.add_argument("--fast", action="store_true", help="as fast as possible")
    la.add_argument("--mode", choices=("full", "pc", "hierarchical"), help="tracking space (default hierarchical)")
    la.add_argument("--compare", action="store_true", help="hierarchical, PC space and full DoF in one run")
    la.add_argument("--frames", type=int, help="only the first N frames")
    la.add_argument("--plot", metavar="FILE.png", help="histogram and time series of the end-to-end latency")
    la.add_argument("--json", action="store_true", help="print one JSON object")
    la.add_argument("--stall-check", type=float, default=2.0, metavar="S",
                    help="first measure for S seconds how often this machine stalls a running thread (a "
                         "hiccup meter: the floor under the p99; reported as machine_stalls; 0: skip)")
    _add_cpu_latency_args(la)
    la.set_defaults(func=cmd_latency)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose + 1, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        return int(args.func(args) or 0)
    except (InputError, FileNotFoundError) as e:
        log.error("%s", e)
        return 2
    except KeyboardInterrupt:
        log.warning("interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
