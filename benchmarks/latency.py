"""Benchmark: end-to-end latency at 30 Hz, frame available → command received in the robot bridge
process over Zenoh on loopback, per stage, with the pipeline's CPU latency request (the default) and
without it; the robot side's reactions (commands stop → stale; sender killed → noticed through
liveliness); and first, two controls for the machine itself, against which the pipeline's tail can
be judged: fixed work paced at 30 Hz (its jitter), and a hiccup meter (how often the host takes the
CPU away for longer than 5, 10, 15 ms).

Frames are rendered before the clock starts (a recording's frames), so the renderer does not share
the two cores with the pipeline. Run: .venv/bin/python benchmarks/latency.py [--seconds S]
"""
from __future__ import annotations

import sys
from pathlib import Path

# benchmarks/retarget.py would shadow the `retarget` package: keep this folder off the path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402

from retarget.retargeter import Retargeter  # noqa: E402
from teleop.bus import BusConfig  # noqa: E402
from teleop.command_sender import CommandSender  # noqa: E402
from teleop.pipeline import BridgeProcess, await_delivery, run_pipeline, wait_for_robot  # noqa: E402
from teleop.realtime import StallWatcher, machine_stalls  # noqa: E402
from tracker.stats import summary  # noqa: E402
from tracker.sources.pacing import Pacer  # noqa: E402
from tracker.sources import open_source  # noqa: E402
from tracker.paths import REPO_ROOT  # noqa: E402
from tracker.fit.tracker import HandTracker, TrackerConfig  # noqa: E402

HAND = REPO_ROOT / "configs" / "hands" / "default.yaml"


def _wait(sender, pred, timeout):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = sender.latest_status()
        if st is not None and pred(st):
            return time.monotonic() - t0
        time.sleep(0.001)
    return None


def machine_jitter(seconds: float) -> dict:
    """A control: fixed numpy work of about the tracker's median (25 small matrix products), paced
    at 30 Hz in one thread with nothing else running. Its tail is the machine's, not ours: on the
    2-core sandbox this shows p99 3-4x its median, the same shape as the pipeline's tail."""
    import numpy as np

    A = np.random.default_rng(0).random((200, 200))

    def work() -> float:
        x = 0.0
        for _ in range(25):
            x += float((A @ A).sum())
        return x

    for _ in range(5):
        work()
    pacer, ms = Pacer(30.0), []
    for _ in range(int(seconds * 30)):
        pacer.wait()
        t = time.perf_counter()
        work()
        ms.append((time.perf_counter() - t) * 1000)
    p = summary(ms)
    return {"bench": "latency.machine_jitter", "runs": len(ms), "ms": p, "p99_over_p50": round(p["p99"] / p["p50"], 2)}


def e2e(frames, bridge: BridgeProcess, bus: BusConfig, cpu_latency_us: int | None, watch: bool = False):
    """The pipeline at 30 Hz to the bridge process, with the CPU latency request held or not: the
    last posture commanded and the figures."""
    from teleop.realtime import request_cpu_latency

    tracker = HandTracker(config=TrackerConfig(defer_verify=True))
    retargeter = Retargeter(HAND)
    tracker.step(frames[0])
    tracker.reset()
    sender = CommandSender(bridge.client_bus(bus), retargeter.robot.name, retargeter.robot.actuated,
                           name=f"bench{cpu_latency_us}")
    wait_for_robot(sender, bridge)
    before = sender.robot_info() or {}
    watcher = StallWatcher(min_gap_ms=10.0) if watch else None
    with request_cpu_latency(cpu_latency_us) as req:
        stats = run_pipeline(frames, tracker, retargeter, sender, Pacer(30.0))
    if watcher is not None:
        watcher.stop()
    info = await_delivery(sender, stats.commands_sent + before.get("accepted", 0), samples=True)
    sender.close()
    ms = info.get("latency_samples_ms", [])[-stats.commands_sent:]  # this run's commands only
    out = {"bench": "latency.e2e", "cpu_latency": req.to_json(), "frames": stats.frames,
           "rate_hz": round(stats.fps(), 2), "e2e_ms": summary(ms),
           "e2e_steady_ms": summary(ms[30:]), "e2e_over_15ms": _share_over(ms, 15.0)}
    if len(ms) == stats.frames:  # every command arrived: sample i is frame i's
        # from the command's send to its arrival (Zenoh, the hand-off pause, the bridge's callback)
        out["after_send_ms"] = summary([e - t for e, t in zip(ms, stats.stage_ms["total"])])
        if watcher is not None:
            # frame i's way from camera to robot: [available, available + e2e]; did the machine stop then?
            hit = [watcher.overlapping(t, t + int(e * 1e6)) for t, e in zip(stats.t_avail_ns, ms)]
            clear = [e for e, h in zip(ms, hit) if not h]
            out.update({"machine_stops_over_10ms": len(watcher.gaps), "frames_during_a_stop": sum(hit),
                        "e2e_ms_frames_without_a_stop": summary(clear),
                        "e2e_over_15ms_without_a_stop": _share_over(clear, 15.0)})
    # the deferred search again (rerace_every) runs in the idle stage, after each command is out
    out["search_again"] = {"searches": tracker.reraces, "switches": tracker.rerace_switches}
    out.update({"stages_ms": stats.stages(), "gc": stats.gc, "commands_sent": stats.commands_sent,
                "commands_accepted": info["accepted"] - before.get("accepted", 0),
                "commands_rejected": info["rejected"]})
    return retargeter.q, out


def _share_over(ms: list, limit: float) -> float:
    return round(sum(x > limit for x in ms) / max(len(ms), 1), 4)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    print(json.dumps(machine_jitter(args.seconds)), flush=True)
    print(json.dumps({"bench": "latency.machine_stalls", **machine_stalls(args.seconds)}), flush=True)
    n = int(args.seconds * 30)
    frames = list(open_source(f"synthetic:frames={n},seed=0,motion=mixed"))
    bus = BusConfig(session=f"bench{os.getpid()}")
    bridge = BridgeProcess(HAND, bus, timeout_ms=200)
    try:
        # the product's default (idle CPUs poll) and the machine's own idle states
        # the product's default, the machine's own idle states, and the default again with a stall
        # watcher beside it (which frames met a stop of the whole machine)
        for cpu_latency_us, watch in ((0, False), (None, False), (0, True)):
            q, out = e2e(frames, bridge, bus, cpu_latency_us, watch)
            print(json.dumps(out), flush=True)
        retargeter = Retargeter(HAND)
        sender = CommandSender(bridge.client_bus(bus), retargeter.robot.name, retargeter.robot.actuated, name="react")
        wait_for_robot(sender, bridge)
        # commands stop: how long until the bridge says stale (timeout 200 ms); the posture is the
        # last one commanded (another would be a jump that the bridge rejects as too fast)
        reactions = []
        for _ in range(5):
            sender.send(q)
            if _wait(sender, lambda s: s.state == "ok", 1.0) is None:
                reactions.append(None)
                continue
            sender.send(q)  # the last command
            t_stop = time.monotonic()
            dt = _wait(sender, lambda s: s.state == "stale", 2.0)
            reactions.append((time.monotonic() - t_stop) * 1000 if dt is not None else None)
        sender.close()
        # a sender killed with SIGKILL: noticed through liveliness
        watcher = CommandSender(bridge.client_bus(bus), retargeter.robot.name, retargeter.robot.actuated,
                                name="watch", liveliness=False)
        code = (
            "import time\n"
            "from teleop.bus import BusConfig\nfrom teleop.command_sender import CommandSender\n"
            "from retarget.robot_hand import RobotHand, RobotHandConfig\n"
            f"h = RobotHand(RobotHandConfig.load({str(HAND)!r}))\n"
            f"s = CommandSender(BusConfig(connect=[{bridge.endpoint!r}], session={bus.session!r}), h.name, h.actuated, name='child')\n"
            "print('ready', flush=True)\n"
            "while True:\n    s.send(h.safe); time.sleep(0.01)\n")
        kills = []
        for _ in range(3):
            child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=str(REPO_ROOT))
            child.stdout.readline()
            _wait(watcher, lambda s: s.state == "ok", 3.0)
            os.kill(child.pid, signal.SIGKILL)
            t_kill = time.monotonic()
            child.wait()
            dt = _wait(watcher, lambda s: s.state == "stale" and s.reason == "sender gone", 3.0)
            kills.append((time.monotonic() - t_kill) * 1000 if dt is not None else None)
        watcher.close()
        print(json.dumps({"bench": "latency.robot_reaction", "timeout_ms": 200,
                          "silence_to_stale_ms": [round(x, 1) if x else None for x in reactions],
                          "sigkill_to_sender_gone_ms": [round(x, 1) if x else None for x in kills]}))
    finally:
        bridge.stop()


if __name__ == "__main__":
    main()
