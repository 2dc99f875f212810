"""Benchmark: tracking accuracy and speed (per stage) on the synthetic Kinect benchmark (the
project's own renderer and surface: labelled ``synthetic``), the held-out suites (another renderer,
motion and postures the tracker was not built on; dev and test splits, each suite apart), a few more
seeds, the real SR305 frames (residual, PNG overlays), and how far the fast round-cone
correspondences depart from exact point-to-triangle distances.

Run: .venv/bin/python benchmarks/tracking.py [--quick]. Prints one JSON object per line.
"""
from __future__ import annotations

import argparse
import json
import platform
from dataclasses import replace
from pathlib import Path

import numpy as np

from tracker.fit.evaluation import BENCHMARK_SPEC, evaluate, recovery_frames, stage_times
from tracker.sources import open_source
from tracker.paths import REPO_ROOT, shared_path
from tracker.stats import summary as stats_summary  # `summary` names the evaluation results here
from tracker.fit.segmentation import SegmentationConfig
from tracker.fit.tracker import HandTracker, TrackerConfig



def _frames(spec: str) -> list:
    return list(open_source(spec))  # rendered up front: the timing is the tracker's alone


def bench_synthetic(spec: str, label: str) -> None:
    frames = _frames(spec)
    tracker = HandTracker()
    tracker.step(frames[0])  # compile the numba kernels before timing
    tracker.reset()
    summary, records, _ = evaluate(frames, tracker)
    summary.update({"bench": "tracking.accuracy", "label": label, "source": spec,
                    "recovery_frames": recovery_frames(records)})
    print(json.dumps(summary))
    stages = stage_times([r for r in records if r.status == "tracking"])
    ms = np.array([r.ms for r in records if r.status == "tracking"])
    print(json.dumps({"bench": "tracking.speed", "label": label, "frames_tracking": len(ms),
                      "ms_per_frame": stats_summary(ms, ("median", "p95")),
                      "stages_ms_median": stages, "init_ms_median": stage_times(records).get("init"),
                      "machine": platform.processor() or platform.machine(), "cores": __import__("os").cpu_count()}))


def bench_proposals(spec: str) -> None:
    """The initial-pose look-up: its time per call, and the initialisation's median time with and
    without it on the same frames (run back to back)."""
    import time

    from tracker.fit.proposals import ProposalTable
    from tracker.fit.segmentation import HandSegmenter

    frames = _frames(spec)
    table = ProposalTable.load()
    seg = HandSegmenter()(frames[0])
    t = []
    for _ in range(50):
        t0 = time.perf_counter()
        table.propose(seg.points, seg.palm_center, 6)
        t.append((time.perf_counter() - t0) * 1000)
    init = {}
    for label, k in (("without", 0), ("with", 6)):
        tracker = HandTracker(config=TrackerConfig(init_proposals=k))
        tracker.step(frames[0])
        tracker.reset()
        _, records, _ = evaluate(frames, tracker)
        init[label] = stage_times(records).get("init")
    # the search again every 10 tracked frames (rerace_every, the default; inline here, as in
    # teleop track and eval): its time on those frames, which the per-frame p95 of the lines above
    # now falls on (a live session runs it in idle(), after each command is out)
    tracker = HandTracker(config=TrackerConfig(rerace_every=10))
    _, _, states = evaluate(frames, tracker, keep_states=True)
    rerace = [s.ms["rerace"] for s in states if "rerace" in s.ms]
    print(json.dumps({"bench": "tracking.proposals", "source": spec, "entries": len(table),
                      "lookup_ms": stats_summary(t, ("median", "p95")), "init_ms_median": init,
                      "rerace_every_10": {"reraces": len(rerace), "switches": tracker.rerace_switches,
                                          "ms": stats_summary(rerace, ("median", "p95"))}}))


def bench_sr305(out_dir: Path) -> None:
    from tracker.sources.frames_dir import FramesDirSource
    from tracker.preview import model_overlay, save_png

    root = shared_path("data", "depth", "sr305", "datasets", "custom")
    if not root.is_dir():
        print(json.dumps({"bench": "tracking.sr305", "skipped": f"not found: {root}"}))
        return
    cam = REPO_ROOT / "configs" / "cameras" / "sr305.yaml"
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        # the SR305 frames are 20 camera frames (0.67 s) apart: check the estimate on every frame
        tracker = HandTracker(config=TrackerConfig(verify_every=1))
        status, residual, iters = {}, [], []
        for fr in FramesDirSource(d, camera=cam):
            st = tracker.step(fr)
            status[st.status] = status.get(st.status, 0) + 1
            if st.residual_mm is not None:
                residual.append(st.residual_mm)
                iters.append(st.iterations)
            if st.theta is not None:
                save_png(out_dir / d.name / f"{Path(fr.meta['path']).stem}.png", model_overlay(fr, tracker.model, st.theta))
        print(json.dumps({"bench": "tracking.sr305", "sequence": d.name, "frames": sum(status.values()),
                          "status": status, "residual_mm": stats_summary(residual, ("median", "max")),
                          "iterations_median": stats_summary(iters, ("median",), 1)["median"], "scale": round(tracker.scale, 3),
                          "overlays": str(out_dir / d.name)}))


def bench_correspondences() -> None:
    from tracker.fit.correspondences import CapsuleSet, mesh_closest_points
    from tracker.model.hand_mesh import build_hand_mesh
    from tracker.model.hand_model import HandModel
    from tracker.model.postures import GESTURES

    m = HandModel()
    cs = CapsuleSet(m)
    mesh = build_hand_mesh(m)
    rng = np.random.default_rng(0)
    diffs = []
    for g in ("open", "relaxed", "fist", "pinch", "point"):
        th = np.zeros(28)
        th[2] = 0.6
        th[6:] = GESTURES[g]
        pose = m.forward(m.clamp(th))
        V = mesh.rigid(pose)
        P = V[rng.choice(len(V), 500, replace=False)] + rng.normal(0, 0.006, (500, 3))
        _, d_exact = mesh_closest_points(V, mesh.faces, P)
        diffs.append(np.abs(d_exact - np.abs(cs.closest(pose, P, front_only=False).distance)) * 1000)
    d = np.concatenate(diffs)
    print(json.dumps({"bench": "tracking.correspondences", "scheme": "round cones vs exact point-to-triangle",
                      "points": len(d), "abs_distance_difference_mm": stats_summary(d, ("median", "p95", "max"))}))


def bench_modes(spec: str, label: str, modes=("full", "pc", "hierarchical")) -> None:
    """Full DoF vs (6+6) PC space vs hierarchical, one after the other on the same frames."""
    from tracker.fit.evaluation import plausibility
    from tracker.fit.synergies import SynergyBasis, default_basis_path

    frames = _frames(spec)
    basis = SynergyBasis.load(default_basis_path())
    for mode in modes:
        tracker = HandTracker(config=TrackerConfig(mode=mode))
        tracker.step(frames[0])
        tracker.reset()
        summary, records, states = evaluate(frames, tracker, keep_states=True)
        tracked = [r for r in records if r.status == "tracking"]
        thetas = np.array([s.theta for s in states if s.theta is not None and s.status != "lost"])
        print(json.dumps({"bench": "tracking.modes", "label": label, "source": spec, "mode": mode,
                          "pcs": tracker.config.pcs if mode != "full" else None,
                          "keypoint_error_mm": summary["keypoint_error_mm"],
                          "fingertip_error_mm": summary["fingertip_error_mm"],
                          "tracking_fraction": summary["tracking_fraction"],
                          "ms_per_frame": stats_summary([r.ms for r in tracked], ("median",)),
                          "solve_ms_median": stage_times(tracked).get("solve"),
                          "plausibility": plausibility(thetas, basis, tracker.model)}))


def bench_heldout(splits=("dev", "test"), label: str = "default", config: TrackerConfig | None = None,
                  segmentation: SegmentationConfig | None = None, side: str = "right",
                  sequences: int | None = None) -> None:
    """The held-out suites (tracker.sim.heldout: another renderer, real motion as made, posed
    gestures, scenes with a person), a cold start per sequence; one line per suite and split.
    ``side`` left: the same sequences mirrored (a left hand), tracked with ``side`` left.
    ``sequences``: a suite's count (None: the suites' defaults, 6 / 8 / 8)."""
    if side != "right":
        config = replace(config or TrackerConfig(), side=side)
    from tracker.sim.heldout import evaluate_suites

    def make() -> HandTracker:
        return HandTracker(config=config, segmentation=segmentation)

    for split in splits:
        for suite, figures in evaluate_suites(make, split, sequences=sequences, side=side).items():
            print(json.dumps({"bench": "tracking.heldout", "label": label, "suite": suite, "split": split,
                              "side": side, **figures}))


def bench_from_truth(split: str = "test") -> None:
    """What tracking alone loses (``evaluate_from_truth``): each held-out sequence started at the
    model's fit of its true keypoints, past the entry, and tracked on; one line per suite."""
    from tracker.fit.evaluation import evaluate_from_truth
    from tracker.sim.heldout import HeldoutSource

    for suite in ("motion", "gestures", "scenes"):
        figures = evaluate_from_truth(HeldoutSource(suite=suite, split=split), HandTracker)
        print(json.dumps({"bench": "tracking.from_truth", "suite": suite, "split": split, **figures}))


def bench_far_look(split: str = "test", every: int = 4) -> None:
    """What the farther look for a lost hand (``SegmentationConfig.z_max_far``) costs and finds, on
    the held-out scenes' frames where the working volume has no hand (every ``every``-th frame):
    the segmentation's milliseconds without and with it, how many frames it gives a hand, and how
    many of those are mostly the target hand's pixels (the renderer's labels)."""
    import time

    from tracker.fit.segmentation import HandSegmenter
    from tracker.sim.heldout import HeldoutSource
    from tracker.sim.keypoint_render import LABEL_HAND

    seg = HandSegmenter()
    frames = [fr for fr in HeldoutSource(suite="scenes", split=split) if fr.meta["sequence_frame"] % every == 0]
    seg(frames[0], far=True)  # compile
    near_ms, far_ms, found, target = [], [], 0, 0
    for fr in frames:
        t0 = time.perf_counter()
        if seg(fr).status == "hand":
            continue
        t1 = time.perf_counter()
        s = seg(fr, far=True)
        t2 = time.perf_counter()
        near_ms.append((t1 - t0) * 1000)
        far_ms.append((t2 - t1) * 1000)
        if s.status == "hand":
            found += 1
            target += bool(np.mean(fr.meta["label"][s.mask] == LABEL_HAND) > 0.5)
    print(json.dumps({"bench": "tracking.far_look", "suite": "scenes", "split": split,
                      "frames_without_hand_in_volume": len(near_ms), "far_look_hand": found,
                      "far_look_target_hand": target,
                      "segment_ms": {"volume": stats_summary(near_ms, ("median", "p95")),
                                     "with_far_look": stats_summary(far_ms, ("median", "p95"))}}))


def bench_surface_ends(split: str = "test", every: int = 4) -> None:
    """What trying a surface larger than a hand at its ends (``SegmentationConfig.surface_ends``)
    costs and changes, on the held-out scenes' frames (every ``every``-th): the segmentation's
    milliseconds without and with it, on the frames where it picks another region; how many of
    those regions are mostly the target hand's pixels (the renderer's labels) without and with it;
    and the frames without a hand that it gives a hand."""
    import time

    from tracker.fit.segmentation import HandSegmenter, SegmentationConfig
    from tracker.sim.heldout import HeldoutSource
    from tracker.sim.keypoint_render import LABEL_HAND

    off, on = HandSegmenter(SegmentationConfig(surface_ends=0)), HandSegmenter()
    frames = [fr for fr in HeldoutSource(suite="scenes", split=split) if fr.meta["sequence_frame"] % every == 0]
    on(frames[0])  # compile

    def target(fr, s) -> bool:
        return s.status == "hand" and bool(np.mean(fr.meta["label"][s.mask] == LABEL_HAND) > 0.5)

    off_ms, on_ms, changed, hand_off, hand_on, nohand_on = [], [], 0, 0, 0, 0
    for fr in frames:
        t0 = time.perf_counter()
        a = off(fr)
        t1 = time.perf_counter()
        b = on(fr)
        t2 = time.perf_counter()
        if not fr.groundtruth.visible:
            nohand_on += b.status == "hand" and a.status != "hand"
        if a.status == b.status and np.array_equal(a.mask, b.mask):
            continue
        changed += 1
        off_ms.append((t1 - t0) * 1000)
        on_ms.append((t2 - t1) * 1000)
        hand_off += target(fr, a)
        hand_on += target(fr, b)
    print(json.dumps({"bench": "tracking.surface_ends", "suite": "scenes", "split": split, "frames": len(frames),
                      "frames_changed": changed, "target_hand_without": hand_off, "target_hand_with": hand_on,
                      "no_hand_frames_given_a_hand": nohand_on,
                      "segment_ms_changed_frames": {"without": stats_summary(off_ms, ("median", "p95")),
                                                    "with": stats_summary(on_ms, ("median", "p95"))}}))


#: segmentation settings measured beside the default (``tracking.segmentation``'s ``variant``):
#: the hand at an end of the arm's axis, off by default (``SegmentationConfig.axis_length``)
SEGMENTATION_VARIANTS = {"axis_ends": {"axis_length": 0.28}}


def bench_segmentation(out_dir: Path, splits=("dev", "test"), every: int = 2, worst: int = 6) -> None:
    """The hand's segmentation alone, apart from the fit (``evaluate_segmentation``), on the
    held-out suites' frames (every ``every``-th): whether it finds the hand (the renderer's
    labels), what else its region holds, and how far its palm centre, where the search places its
    hypotheses, lies from the true palm; one line per suite and split, and a PNG per suite and
    split in ``out_dir`` of the ``worst`` frames by that distance (``segmentation_preview``); then
    the same per ``SEGMENTATION_VARIANTS`` setting (lines with its ``variant`` and ``settings``, no
    PNG; the default's ``variant`` is ``default``)."""
    import heapq

    from tracker.fit.segmentation import HandSegmenter, SegmentationConfig
    from tracker.preview import save_png, segmentation_preview, tile
    from tracker.sim.heldout import segmentation_suites

    for split in splits:
        kept: dict[str, list] = {}

        def keep(suite, fr, seg, mm) -> None:
            # the picture now (the frame is not kept): a heap of the largest distances
            heap = kept.setdefault(suite, [])
            item = (mm, fr.index)
            if len(heap) < worst or item > heap[0][:2]:
                img = segmentation_preview(fr, seg, fr.groundtruth.keypoints_m, seg.palm_center)
                (heapq.heappush if len(heap) < worst else heapq.heappushpop)(heap, (mm, fr.index, img))

        for suite, figures in segmentation_suites(split, every=every, on_frame=keep).items():
            line = {"bench": "tracking.segmentation", "suite": suite, "split": split, "variant": "default", **figures}
            heap = sorted(kept.get(suite, []), reverse=True)
            if heap:
                path = save_png(out_dir / f"segmentation_{split}_{suite}.png", tile([im for _, _, im in heap], 3))
                line["worst_palm_centres_png"] = str(path)
                line["worst_palm_centre_mm"] = [round(mm, 1) for mm, _, _ in heap]
            print(json.dumps(line))
    for name, settings in SEGMENTATION_VARIANTS.items():
        segmenter = HandSegmenter(SegmentationConfig(**settings))
        for split in splits:
            for suite, figures in segmentation_suites(split, every=every, segmenter=segmenter).items():
                print(json.dumps({"bench": "tracking.segmentation", "suite": suite, "split": split, "variant": name,
                                  "settings": settings, **figures}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="the benchmark sequence only")
    ap.add_argument("--out", default=str(REPO_ROOT / "out" / "bench"), help="folder for PNG overlays")
    args = ap.parse_args()
    bench_synthetic(BENCHMARK_SPEC, "benchmark")
    bench_heldout(("test",) if args.quick else ("dev", "test"))
    if not args.quick:
        for seed in (1, 2):
            bench_synthetic(f"synthetic:frames=300,seed={seed},motion=mixed,exit_every=150", f"seed {seed}")
        bench_modes(BENCHMARK_SPEC, "benchmark")
        bench_proposals(BENCHMARK_SPEC)
        for inc in ("occlude_ring_pinky", "merge_ring_pinky"):
            bench_modes(f"synthetic:frames=240,seed=3,motion=mixed,incomplete={inc}", inc)
        # what the rules for entering hands and for slices at the far limit bring (the test split)
        bench_heldout(("test",), "entry and far-limit rules off", TrackerConfig(predict_gain=0.0, init_border_px=0),
                      SegmentationConfig(max_beyond=1.0))
        # a live session's tracker: the whole-frame check and the search again deferred to idle(),
        # after each frame, the search in pieces over several frames (teleop run, demo, latency)
        bench_heldout(("test",), "live: check and search deferred", TrackerConfig(defer_verify=True))
        # a left hand: the test split mirrored (the same sequences: a gap is the tracker's asymmetry)
        bench_heldout(("test",), "left hand", side="left")
        # the default suites' 6-8 sequences let one sequence move a figure by millimetres (and the
        # same code gave other figures on another machine): three times as many, the test split
        bench_heldout(("test",), "24 sequences a suite", sequences=24)
        # the same 24 without the check that holds back fresh fits away from the arm's hand end
        # (TrackerConfig.init_axis_offset): what it changes on sequences it was not tuned on
        bench_heldout(("test",), "24 sequences a suite, arm's-end check off", TrackerConfig(init_axis_offset=0.0),
                      sequences=24)
        bench_from_truth()
        bench_segmentation(Path(args.out) / "segmentation")
        bench_far_look()
        bench_surface_ends()
        bench_sr305(Path(args.out) / "sr305")
        bench_correspondences()


if __name__ == "__main__":
    main()
