"""The ``teleop`` command line. Every command has ``--help``."""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from tracker.errors import InputError
from tracker.fit import BENCHMARK_SPEC  # `teleop eval synthetic` alone (a string: no tracker import)

from . import session as _session_clock  # noqa: F401 - the start-up figure counts from this import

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
            "side=right|left,noise=1|0,exit_every=N,exit_frames=N,shape=render|default]', "
            "'heldout:suite=motion|gestures|scenes,split=dev|test[,sequences=N,frames=N,color=...,side=right|left]' or "
            "'kinect[:frames=N,fakenect=DUMP_DIR,timeout=S]'")


# ----------------------------------------------------------------------------- render
def cmd_render(args) -> int:
    from tracker.sim.session_dir import render_session
    from tracker.sim.source import SyntheticSource

    src = SyntheticSource(frames=args.frames, seed=args.seed, motion=args.motion, side=args.side,
                          noise=not args.no_noise, exit_every=args.exit_every)
    t0 = time.perf_counter()
    with _progress() as prog:
        task = prog.add_task("rendering", total=args.frames)
        n = render_session(src, args.out, args.previews, progress=lambda: prog.advance(task))
    dt = time.perf_counter() - t0
    log.info("wrote %d frames to %s in %.1f s (%.1f frames/s); previews in %s/preview", n, args.out, dt, n / dt,
             args.out)
    print(json.dumps({"frames": n, "out": str(args.out), "seconds": round(dt, 2)}))
    return 0


# ----------------------------------------------------------------------------- frames info
def cmd_frames_info(args) -> int:
    from tracker.sources.info import survey

    src = _open(args, args.dir)
    with _progress() as prog:
        task = prog.add_task("reading", total=len(src) if hasattr(src, "__len__") else None)
        out = {"path": args.dir, **survey(src, args.preview, progress=lambda: prog.advance(task))}
    _print_result(out, args.json)
    return 0


def cmd_frames_fakenect(args) -> int:
    from tracker.sources.kinect import write_fakenect_dump

    n = write_fakenect_dump(_open(args, args.source), args.out, tail_frames=args.tail)
    log.info("wrote a fakenect dump of %d frames to %s", n, args.out)
    print(json.dumps({"frames": n, "out": args.out}))
    return 0


# ----------------------------------------------------------------------------- mesh
def cmd_mesh(args) -> int:
    from tracker.model.hand_mesh import export_hand

    print(json.dumps(export_hand(args.out, args.side, args.gesture)))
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
    if getattr(args, "rerace_every", None) is not None:
        if args.rerace_every < 0:
            raise InputError(f"--rerace-every must be >= 0, got {args.rerace_every}")
        kw["rerace_every"] = args.rerace_every
    return HandTracker(config=TrackerConfig(**kw))


def _agree_side(args, spec: str, side: str) -> None:
    """A source that shows a known hand (held-out, synthetic) decides the tracked side; ``--side``
    may only agree with it."""
    if side not in ("right", "left"):
        return  # the source refuses it itself
    if getattr(args, "side", None) and args.side != side:
        raise InputError(f"source '{spec}' shows a {side} hand but --side says {args.side}: "
                         f"give side={args.side} in the source or leave --side out")
    args.side = side


def _open(args, spec: str):
    from tracker.sources import open_source

    kw = {"camera": args.camera} if getattr(args, "camera", None) else {}
    src = open_source(spec, **kw)
    if isinstance(getattr(src, "side", None), str):
        _agree_side(args, spec, src.side)
    return src


def cmd_track(args) -> int:
    from tracker.track_file import track_to_file

    src = _open(args, args.source)
    tracker = _tracker_from_args(args)
    with _progress() as prog:
        task = prog.add_task("tracking", total=len(src) if hasattr(src, "__len__") else None)
        counts = track_to_file(src, tracker, args.out, args.frames, args.overlay, args.overlay_every,
                               progress=lambda: prog.advance(task))
    print(json.dumps({"out": str(args.out), "frames": sum(counts.values()), "status": counts}))
    return 0


def _eval_heldout(args) -> int:
    """``teleop eval heldout[:split=dev|test,sequences=N,frames=N]``: every held-out suite, one key
    each; ``heldout:suite=NAME,...``: that suite alone (a cold start per sequence either way)."""
    from tracker.fit.evaluation import evaluate_sequences
    from tracker.sim.heldout import evaluate_suites
    from tracker.sources.registry import parse_spec_options

    def make():
        return _tracker_from_args(args)

    with _progress() as prog:
        task = prog.add_task("evaluating", total=None)
        if "suite=" in args.source or args.source.startswith("heldout_"):
            src = _open(args, args.source)  # (the source's hand decides the tracked side)
            out, _ = evaluate_sequences(src, make, progress=lambda: prog.advance(task))
            out = {"source": args.source, **out}
        else:
            opts = parse_spec_options(args.source, {"split": str, "sequences": int, "frames": int, "side": str})
            side = opts.get("side", "right")
            _agree_side(args, args.source, side)  # an unknown side: the suites' source refuses it
            out = evaluate_suites(make, opts.get("split", "dev"), opts.get("sequences"), opts.get("frames"),
                                  progress=lambda: prog.advance(task), side=side)
    _print_result(out, args.json)
    return 0


def cmd_eval(args) -> int:
    from tracker.fit.evaluation import evaluate_source

    if args.source == "heldout" or args.source.startswith(("heldout:", "heldout_")):
        return _eval_heldout(args)
    spec = BENCHMARK_SPEC if args.source == "synthetic" else args.source
    src = _open(args, spec)
    tracker = _tracker_from_args(args)
    with _progress() as prog:
        task = prog.add_task("evaluating", total=len(src) if hasattr(src, "__len__") else None)
        summary, records, kept = evaluate_source(src, tracker, keep_frames=400 if args.plot else 0,
                                                 progress=lambda: prog.advance(task))
    if not any(r.keypoint_error_mm is not None for r in records):
        log.warning("%s has no ground truth: errors are null", args.source)
    summary["source"] = spec
    if args.plot:
        from .plots import plot_eval

        plot_eval(records, kept, args.plot, title=spec)
        log.info("plot written to %s", args.plot)
    _print_result(summary, args.json)
    return 0


# ----------------------------------------------------------------------------- synergies
DEFAULT_SYNERGIES_COMMAND = "teleop synergies fit corpus --out tracker/data/synergies_default.npz"


def cmd_synergies_fit(args) -> int:
    from tracker.fit.synergies import fit_basis_file

    basis, X, summary = fit_basis_file(args.data, args.out, args.pcs, args.variance,
                                       command=f"teleop synergies fit {args.data} --out {args.out}")
    if args.plot:
        from .plots import plot_synergies

        summary["plots"] = [str(p) for p in plot_synergies(basis, X, args.plot)]
    _print_result(summary, args.json)
    return 0


def cmd_synergies_compare(args) -> int:
    from tracker.fit.synergies import SynergyBasis, compare_bases

    out = {"a": args.a, "b": args.b, **compare_bases(SynergyBasis.load(args.a), SynergyBasis.load(args.b), args.pcs)}
    _print_result(out, args.json)
    return 0


# ----------------------------------------------------------------------------- robot hands
HANDS_DIR = Path(__file__).resolve().parents[1] / "configs" / "hands"


def cmd_hands_list(args) -> int:
    from retarget.hand_report import list_hands

    rows = list_hands(HANDS_DIR, relative_to=HANDS_DIR.parents[1])
    if args.json:
        print(json.dumps(rows))
    else:
        for r in rows:
            print(f"{r['config']:36s} " + (f"{r['name']:16s} {r['actuated']:2d} actuated, {r['mimic']} mimic, "
                                            f"fingers {', '.join(r['fingers'])}" if r["ok"] else f"ERROR {r['error']}"))
    return 0


def cmd_hands_check(args) -> int:
    from retarget.hand_report import check_hand

    out = check_hand(args.config, cache=not args.no_cache)
    if args.out:
        from retarget.hand_pictures import hand_sheet

        sheet = hand_sheet(args.config, args.out, cache=not args.no_cache)
        out["sheet"] = str(sheet.path)
        out["sheet_min_robot_coverage"] = sheet.to_json()["min_robot_coverage"]
    _print_result(out, args.json)
    return 0


def cmd_hands_show(args) -> int:
    """PNG sheet of the robot hand in the retargeter's postures for the human gestures."""
    from retarget.hand_pictures import hand_sheet

    out = hand_sheet(args.config, args.out, size=args.size, gestures=args.gesture, cache=not args.no_cache,
                     palette_colors=args.colors).to_json()
    if not args.json:
        out.pop("coverage")
    _print_result(out, args.json)
    return 0


def cmd_retarget(args) -> int:
    from retarget.retarget_file import retarget_file
    from retarget.retargeter import Retargeter

    rt = Retargeter(args.hand, method=args.method, refine=args.refine, cutoff_hz=args.cutoff)
    print(json.dumps(retarget_file(args.file, args.out, rt)))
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
    from .robot_bridge import RobotBridge, SafetyConfig, serve

    bus = _bus_from_args(args)
    if not bus.listen and not bus.connect:
        bus.listen = ["tcp/127.0.0.1:7447"]
    safety = SafetyConfig(timeout_ms=args.timeout_ms, safe=args.safe, max_velocity=args.max_velocity,
                          resume_speed=args.resume_speed, safe_speed=args.safe_speed, jump=args.jump)
    bridge = RobotBridge(args.hand, bus, safety, ros2_topic=args.ros2_topic, ros2_domain=args.ros2_domain)
    print(json.dumps(serve(bridge, args.seconds, args.exit_with_parent)))
    return 0


# ----------------------------------------------------------------------------- demo / run
def _session(args, source: str, source_process: bool) -> int:
    """`teleop demo` and `teleop run`: options from the arguments, a status line, the summary."""
    from .session import RecordOptions, SessionOptions, run_session
    from .status_line import StatusLine

    record = RecordOptions(args.record, args.foxglove, args.foxglove_port, args.compression, args.color_compression,
                           args.rollover_mb, args.rollover_s)
    opts = SessionOptions(source, args.hand, args.seconds, 0.0 if getattr(args, "fast", False) else args.rate,
                          getattr(args, "mode", None) or "hierarchical",
                          _bus_from_args(args) if getattr(args, "bus", None) else None,
                          not getattr(args, "no_bridge", False), source_process, args.ros2_topic, args.ros2_domain,
                          record, _cpu_latency_us(args), getattr(args, "takeover", False))
    with StatusLine(quiet=args.quiet) as line:  # on stderr, only when it is a terminal
        summary = run_session(opts, line.update)
    _print_result(summary, args.json)
    return 0


def cmd_demo(args) -> int:
    """The main job: synthetic Kinect frames at 30 Hz (a camera process) → tracker (hierarchical) →
    retargeter (the default hand) → Zenoh on loopback → a robot bridge process; a live status line
    and a closing summary; Ctrl-C stops both."""
    from .session import demo_source

    return _session(args, demo_source(args.seconds, args.rate, args.seed), source_process=True)


def cmd_run(args) -> int:
    """Any frame source through the pipeline to a robot bridge."""
    return _session(args, args.source, source_process=False)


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
            out = play(args.file, rate, args.foxglove_port if args.foxglove else None, tick)
    _print_result(out, args.json)
    return 0


def cmd_latency(args) -> int:
    """Latency test on a recording: replayed through the whole pipeline to a robot bridge process."""
    from .latency import latency_report
    from .status_line import StatusLine

    if args.stall_check < 0:
        raise InputError(f"--stall-check must be >= 0 s (0: skip it), got {args.stall_check:g}")
    modes = ("hierarchical", "pc", "full") if args.compare else (args.mode or "hierarchical",)
    with StatusLine(quiet=args.quiet, label="latency") as line:
        out = latency_report(args.file, args.hand, modes, 0.0 if args.fast else args.rate, args.frames, args.plot,
                             _cpu_latency_us(args), args.stall_check, progress=line.update, phase=line.set_label)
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
    p.add_argument("--rerace-every", type=int, metavar="N",
                   help="every N tracked frames, search the frame afresh and take the clearly better fit "
                        "(default 10; 0: off; costs an initialisation, 40-60 ms, on those frames; a live "
                        "session runs it after each command is out, spread over three to five frames)")


def _add_ros2_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ros2-topic", metavar="TOPIC",
                   help="the robot bridge also publishes what it applies (validated, rate-limited) as ROS 2 "
                        "sensor_msgs/JointState on TOPIC, as rmw_zenoh does (a ROS 2 driver reaches it through the "
                        "bus config's router or endpoints)")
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


def _add_quiet_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no live status line (it is drawn on stderr only when that is a terminal); the summary "
                        "on stdout is the same")


def _add_cpu_latency_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cpu-latency-us", type=int, default=0, metavar="US",
                   help="while running, hold a PM QoS request (/dev/cpu_dma_latency) for CPU wake-up latency of at "
                        "most US µs (default 0: idle CPUs poll instead of sleeping; frames start on a warm CPU)")
    p.add_argument("--no-cpu-latency", action="store_true",
                   help="leave the CPUs' idle states alone (less power, slower frames after idle)")


def _cpu_latency_us(args) -> int | None:
    """The CPU latency request of ``--cpu-latency-us`` / ``--no-cpu-latency`` (None: none)."""
    if args.cpu_latency_us < 0:
        raise InputError(f"--cpu-latency-us must be >= 0 µs, got {args.cpu_latency_us}")
    return None if args.no_cpu_latency else args.cpu_latency_us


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
    e.add_argument("source", help=_source_help() + "; 'synthetic' alone: the benchmark; 'heldout[:split=dev|test,"
                   "sequences=N,frames=N,side=right|left]': the held-out suites (another renderer, real motion as "
                   "made, scenes), one key each; side=left mirrors them and tracks a left hand")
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
    hc.add_argument("--out", metavar="DIR", help="also write the picture sheet of `teleop hands show` to DIR")
    hc.set_defaults(func=cmd_hands_check)
    hw = hsub.add_parser("show", help="PNG pictures of the robot hand in the retargeter's postures",
                         description="Draw the robot hand's URDF geometry (visual meshes; else collision geometry; "
                                     "else capsules between link frames) in the postures the retargeter gives for "
                                     "human gestures (open, fist, pinch, tripod, point, victory, thumb up, spread), "
                                     "each beside the human hand model in the same gesture, from two viewpoints, "
                                     "into DIR/NAME.png. Software rendering: no display or OpenGL needed.")
    hw.add_argument("config", help="robot hand config (YAML)")
    hw.add_argument("--out", required=True, metavar="DIR", help="folder for the PNG sheet")
    hw.add_argument("--size", type=int, default=200, help="pixels per picture (default 200)")
    hw.add_argument("--gesture", action="append",
                    help="only these gestures (repeatable; default: all eight)")
    hw.add_argument("--colors", type=int, default=0, metavar="N",
                    help="store the PNG with N colours (smaller; docs/hands use --size 120 --colors 64)")
    hw.add_argument("--no-cache", action="store_true", help="refit the synergy map instead of using the cache")
    hw.add_argument("--json", action="store_true", help="print one JSON object (with the coverage per picture)")
    hw.set_defaults(func=cmd_hands_show)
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
    rb.add_argument("--safe", choices=("hold", "safe"), default="hold",
                    help="when stale: hold, or move to the safe posture and switch torque off there")
    rb.add_argument("--max-velocity", type=float, default=8.0, metavar="RAD_S",
                    help="the applied target never moves faster (rad/s, by the bridge's clock)")
    rb.add_argument("--resume-speed", type=float, default=1.0, metavar="RAD_S",
                    help="speed from the measured position after a start, a silence, a new sender or a takeover")
    rb.add_argument("--safe-speed", type=float, default=0.5, metavar="RAD_S", help="speed towards the safe posture")
    rb.add_argument("--jump", choices=("ramp", "reject"), default="ramp",
                    help="a command beyond the speed limit: accept and move at the limit, or reject it (too_fast)")
    _add_ros2_args(rb)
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
    _add_quiet_arg(d)
    d.set_defaults(func=cmd_demo)

    r = sub.add_parser("run", help="a frame source → tracker → retargeter → robot bridge over Zenoh",
                       description="Run the pipeline on any source, with a robot bridge process on loopback.")
    r.add_argument("--source", required=True, help=_source_help())
    r.add_argument("--hand", default=str(HANDS_DIR / "default.yaml"), help="robot hand config (YAML)")
    r.add_argument("--seconds", type=float, default=0.0, help="stop after S seconds (0: the whole source)")
    r.add_argument("--rate", type=float, default=30.0, help="frame rate, Hz (0: as fast as possible)")
    r.add_argument("--mode", choices=("full", "pc", "hierarchical"), help="tracking space (default hierarchical)")
    r.add_argument("--bus", help="bus config (YAML)")
    r.add_argument("--takeover", action="store_true",
                   help="become the robot's active sender even while another sender still commands it")
    r.add_argument("--no-bridge", action="store_true",
                   help="do not start a bridge: send to the one the bus config connects to (another machine)")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    _add_record_args(r)
    _add_ros2_args(r)
    _add_cpu_latency_args(r)
    _add_quiet_arg(r)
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
    _add_quiet_arg(la)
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
