"""Tracking accuracy and speed against ground truth (the `teleop eval` JSON contract)."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from tracker.frame import Frame
from tracker.model.hand_model import FINGERTIP_KEYPOINTS, N_POSE, palm_centre
from tracker.hand_state import HandState
from tracker.fit import BENCHMARK_SPEC  # noqa: F401 - re-exported
from tracker.stats import summary
from tracker.fit.tracker import HELD_AT_IMAGE_EDGE, HELD_OFF_ARM_END, HELD_ON_A_PIECE, LOST_ON_A_PIECE, NOT_A_HAND, \
    HandTracker

log = logging.getLogger(__name__)


@dataclass
class EvalRecord:
    frame: int
    status: str
    visible: bool | None
    keypoint_error_mm: np.ndarray | None  # (21,)
    joint_error_deg: np.ndarray | None  # (22,)
    ms: float
    stages: dict = field(default_factory=dict)
    residual_mm: float | None = None


def _idle(tracker) -> None:
    """The tracker's work after a frame is out (``HandTracker.idle``), where it has any (a scripted
    stand-in need not)."""
    idle = getattr(tracker, "idle", None)
    if idle is not None:
        idle()


def evaluate(frames: Iterable[Frame], tracker: HandTracker, on_frame: Callable | None = None,
             keep_states: bool = False) -> tuple[dict, list[EvalRecord], list[HandState]]:
    """Run the tracker over frames; return the summary (contract), per-frame records and states.

    Errors are taken over frames whose hand is visible and that have an estimate; the tracking
    fraction over frames whose hand is visible (all frames when there is no visibility).
    Speed: the wall time of ``tracker.step`` per frame (segmentation + correspondences + solve);
    ``tracker.idle()`` follows each frame untimed, as in a pipeline (a deferred tracker's whole-frame
    check and search again run there; nothing for an inline one).
    """
    records: list[EvalRecord] = []
    states: list[HandState] = []
    for fr in frames:
        t = time.perf_counter()
        st = tracker.step(fr)
        ms = (time.perf_counter() - t) * 1000
        _idle(tracker)  # as a pipeline does after publishing (a deferred tracker's check and search)
        gt = fr.groundtruth
        kerr = jerr = None
        vis = None if gt is None else bool(gt.visible)
        if gt is not None and gt.visible and st.keypoints_m is not None and gt.keypoints_m is not None:
            kerr = np.linalg.norm(st.keypoints_m - gt.keypoints_m, axis=1) * 1000
            if gt.theta is not None:
                jerr = np.degrees(np.abs(st.theta[N_POSE:] - gt.theta[N_POSE:]))
        records.append(EvalRecord(fr.index, st.status, vis, kerr, jerr, ms, dict(st.ms), st.residual_mm))
        if keep_states:
            states.append(st)
        if on_frame is not None:
            on_frame(fr, st)
    return summarize(records), records, states


def _keypoint_errors(records: list[EvalRecord]) -> tuple[np.ndarray, np.ndarray]:
    """All keypoint errors (mm) of the records, and those of the fingertips alone."""
    if not records:
        return np.zeros(0), np.zeros(0)
    return (np.concatenate([r.keypoint_error_mm for r in records]),
            np.concatenate([r.keypoint_error_mm[list(FINGERTIP_KEYPOINTS)] for r in records]))


def summarize(records: list[EvalRecord]) -> dict:
    with_err = [r for r in records if r.keypoint_error_mm is not None]
    kp, tips = _keypoint_errors(with_err)
    joints = [r.joint_error_deg for r in with_err if r.joint_error_deg is not None]
    visible = [r for r in records if r.visible is not False]
    ms = np.array([r.ms for r in records]) if records else np.zeros(0)
    out = {
        "frames": len(records),
        "keypoint_error_mm": summary(kp, ("mean", "p95")),
        "fingertip_error_mm": summary(tips, ("mean", "p95")),
        "joint_angle_error_deg": {"mean": round(float(np.mean(np.concatenate(joints))), 3) if joints else None},
        "tracking_fraction": round(sum(r.status == "tracking" for r in visible) / max(len(visible), 1), 4),
        "ms_per_frame": summary(ms, ("median", "p95")),
        "fps": round(1000.0 / float(np.mean(ms)), 1) if ms.size else None,
    }
    residuals = [r.residual_mm for r in records if r.residual_mm is not None and np.isfinite(r.residual_mm)]
    if residuals:
        out["residual_mm"] = summary(residuals, ("median",))
    return out


def recovery_frames(records: list[EvalRecord]) -> list[int]:
    """For each return of the hand into view, the frames until the status is tracking again."""
    out = []
    for i in range(1, len(records)):
        if records[i].visible and records[i - 1].visible is False:
            k = 0
            while i + k < len(records) and records[i + k].status != "tracking":
                k += 1
            out.append(k)
    return out


def stage_times(records: list[EvalRecord]) -> dict:
    """Median milliseconds per stage over frames that have the stage."""
    keys = sorted({k for r in records for k in r.stages})
    return {k: summary([r.stages[k] for r in records if k in r.stages], ("median",))["median"] for k in keys}


def plausibility(thetas: np.ndarray, basis, model, limit_tol_deg: float = 0.5) -> dict:
    """How plausible estimated postures are (paper Fig. 8): Mahalanobis distance under the PCA
    model, the fraction of joint angles resting on a joint limit, and the interpenetration of
    fingers (mean over frames of the summed penetration depth of phalanges of different fingers)."""
    from tracker.fit.correspondences import CapsuleSet
    from tracker.fit.energies import CollisionTerm

    th = np.atleast_2d(thetas)
    post = th[:, N_POSE:]
    tol = np.radians(limit_tol_deg)
    at_limit = (post <= model.lower[N_POSE:] + tol) | (post >= model.upper[N_POSE:] - tol)
    coll = CollisionTerm(CapsuleSet(model), tolerance=0.0)
    pen = []
    for t in th:
        _, _, _, p, hit = coll._penetration(model, model.forward(t))
        pen.append(float(p[hit].sum()) * 1000)
    maha = basis.mahalanobis(post, floor=1e-3)
    return {"mahalanobis": summary(maha, ("mean", "p95")), "joint_limit_fraction": round(float(at_limit.mean()), 4),
            "interpenetration_mm": summary(pen, ("mean", "p95"))}


def evaluate_source(frames: Iterable[Frame], tracker: HandTracker, keep_frames: int = 0,
                    progress: Callable | None = None) -> tuple[dict, list[EvalRecord], dict]:
    """``evaluate`` plus the per-stage medians and recovery frames (``teleop eval``); keeps up to
    about ``keep_frames`` (frame, state) pairs for plots, thinned evenly over long runs."""
    keep: dict = {}

    def on_frame(fr, st):
        if progress:
            progress()
        if keep_frames:
            keep[fr.index] = (fr, st)
            if len(keep) > keep_frames:  # bound memory: keep every other frame of the older ones
                for k in list(keep)[:-keep_frames:2]:
                    keep.pop(k, None)

    result, records, _ = evaluate(frames, tracker, on_frame)
    result["stages_ms"] = stage_times(records)
    rec = recovery_frames(records)
    if rec:
        result["recovery_frames"] = rec
    return result, records, keep


#: how a tracked fit more than 25 mm off is wrong (``wrong_fit_kind``), in the order they are tested
WRONG_FIT_KINDS = ("palm_flipped", "palm_misplaced", "rotated", "finger_slot", "posture")


def _palm_frame(kp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Palm centre (wrist and four knuckles), unit palm normal (index knuckle x pinky knuckle
    from the wrist) and unit axis (wrist to middle knuckle) of 21 keypoints (MediaPipe order)."""
    centre = palm_centre(kp)
    n = np.cross(kp[5] - kp[0], kp[17] - kp[0])
    a = kp[9] - kp[0]
    return centre, n / max(np.linalg.norm(n), 1e-12), a / max(np.linalg.norm(a), 1e-12)


def wrong_fit_kind(fit: np.ndarray, truth: np.ndarray) -> str:
    """How a fit's 21 keypoints (metres, MediaPipe order) are wrong against the truth's, the first
    that holds of: the palm turned over (its normal more than 90 degrees off: the back where the
    palm is), the palm misplaced (its centre more than 30 mm off), the hand rotated (its axis more
    than 30 or its normal more than 40 degrees off), the four fingers one slot off (each matched to
    its neighbour's chain fits 30% better), else a wrong posture."""
    c_f, n_f, a_f = _palm_frame(np.asarray(fit, dtype=float))
    c_t, n_t, a_t = _palm_frame(np.asarray(truth, dtype=float))
    normal = np.degrees(np.arccos(np.clip(n_f @ n_t, -1.0, 1.0)))
    axis = np.degrees(np.arccos(np.clip(a_f @ a_t, -1.0, 1.0)))
    if normal > 90.0:
        return "palm_flipped"
    if np.linalg.norm(c_f - c_t) > 0.030:
        return "palm_misplaced"
    if axis > 30.0 or normal > 40.0:
        return "rotated"
    chains = [list(range(5 + 4 * i, 9 + 4 * i)) for i in range(4)]  # index .. pinky

    def chain_error(shift: int) -> float:
        e = [np.linalg.norm(fit[chains[i]] - truth[chains[i + shift]], axis=1).mean()
             for i in range(4) if 0 <= i + shift < 4]
        return float(np.mean(e))

    if min(chain_error(1), chain_error(-1)) < 0.7 * chain_error(0):
        return "finger_slot"
    return "posture"


#: the held-out suites (tracker.sim.heldout): made by another renderer from motion and postures the
#: tracker was not built on; ``dev`` to tune on, ``test`` to report
HELDOUT_SUITES = ("motion", "gestures", "scenes")


#: the reasons of the fresh fits held back by a check of their own, by the check's name
_HELD_BACK = {HELD_AT_IMAGE_EDGE: "image_edge", HELD_OFF_ARM_END: "arm_end", HELD_ON_A_PIECE: "piece"}


def _dropped_by_check(reason: str) -> str | None:
    """The name of the whole-frame check's rule that dropped an estimate (``lost`` with its
    reason), or None."""
    if reason == LOST_ON_A_PIECE:
        return "piece"
    if reason.startswith(f"{NOT_A_HAND}: "):
        return "not_a_hand"
    return None


def evaluate_sequences(frames: Iterable[Frame], make_tracker: Callable[[], HandTracker],
                       progress: Callable | None = None) -> tuple[dict, list[EvalRecord]]:
    """Each sequence (``frame.meta["sequence"]``) from a cold start with a tracker of its own, and
    the figures that judge a tracker on data it was not built on: accuracy on the frames it calls
    ``tracking``, how honest that status is, how soon it tracks after the hand enters, whether it
    claims a hand where there is none."""
    records: list[EvalRecord] = []
    entry, init_ms, elsewhere = [], [], 0
    kinds = dict.fromkeys(WRONG_FIT_KINDS, 0)
    tracker, current, entered, tracked_once = None, object(), None, False
    nohand_tracking = nohand_frames = with_hand = 0
    by_seq: dict = {}  # sequence -> mean keypoint errors (mm) of its frames reported tracking
    # fresh fits held back by a check of their own, and how many of them were more than 25 mm off
    held = {name: {"fits": 0, "over_25mm": 0} for name in _HELD_BACK.values()}
    # estimates dropped by the whole-frame check, and how many of them were more than 25 mm off or
    # had no hand in view (a tracker that checks in ``idle()``, ``defer_verify``, reports no reason
    # for them: None then, not zeros)
    dropped = {name: {"estimates": 0, "over_25mm": 0} for name in ("not_a_hand", "piece")}
    deferred = False
    for fr in frames:
        seq = fr.meta.get("sequence")
        if tracker is None or seq != current:
            tracker, current, entered, tracked_once = make_tracker(), seq, None, False
            deferred |= bool(getattr(getattr(tracker, "config", None), "defer_verify", False))
        t = time.perf_counter()
        st = tracker.step(fr)
        ms = (time.perf_counter() - t) * 1000
        _idle(tracker)  # as a pipeline does after publishing (a deferred tracker's check and search)
        gt = fr.groundtruth
        vis = gt is not None and bool(gt.visible)
        kerr = None
        if vis and st.keypoints_m is not None:
            kerr = np.linalg.norm(st.keypoints_m - gt.keypoints_m, axis=1) * 1000
        if "init" in st.ms:
            init_ms.append(st.ms["init"])
        kind = _HELD_BACK.get(st.reason)
        if st.status == "init" and kind is not None:
            held[kind]["fits"] += 1
            held[kind]["over_25mm"] += int(kerr is not None and kerr.mean() > 25)
        rule = _dropped_by_check(st.reason) if st.status == "lost" and st.reason else None
        if rule is not None:
            dropped[rule]["estimates"] += 1
            dropped[rule]["over_25mm"] += int(kerr is None or kerr.mean() > 25)
        if not vis:
            nohand_frames += 1
            nohand_tracking += st.status == "tracking"
        else:
            if entered is None:
                entered = fr.index
                with_hand += 1
            if st.status == "tracking" and not tracked_once:
                entry.append(fr.index - entered)
                tracked_once = True
            if kerr is not None and st.status == "tracking" and kerr.mean() > 80:
                elsewhere += 1
            if kerr is not None and st.status == "tracking" and kerr.mean() > 25:
                kinds[wrong_fit_kind(st.keypoints_m, gt.keypoints_m)] += 1
        records.append(EvalRecord(fr.index, st.status, vis, kerr, None, ms, dict(st.ms), st.residual_mm))
        if kerr is not None and st.status == "tracking":
            by_seq.setdefault(seq, []).append(float(kerr.mean()))
        if progress:
            progress()
    visible = [r for r in records if r.visible]
    tracking = [r for r in visible if r.status == "tracking" and r.keypoint_error_mm is not None]
    kp, tips = _keypoint_errors(tracking)
    means = np.array([r.keypoint_error_mm.mean() for r in tracking])
    out = {
        "frames": len(records), "frames_with_hand": len(visible),
        "tracking_fraction": round(len(tracking) / max(len(visible), 1), 4),
        "keypoint_error_mm": summary(kp, ("mean", "p95")),  # over the frames reported tracking
        "fingertip_error_mm": summary(tips, ("mean", "p95")),
        "tracking_over_25mm": round(float(np.mean(means > 25)), 4) if len(means) else None,  # status honesty
        "tracking_elsewhere": round(elsewhere / max(len(tracking), 1), 4),  # > 80 mm: another object
        # how the tracked frames over 25 mm are wrong (``wrong_fit_kind``): counts of frames
        "tracking_over_25mm_kinds": kinds,
        "no_hand_frames": nohand_frames, "no_hand_frames_reported_tracking": nohand_tracking,
        "sequences_with_hand": with_hand, "sequences_never_tracking": with_hand - len(entry),
        "frames_to_tracking_after_entry": summary(entry, ("n", "median", "max")),
        "within_3_frames": round(float(np.mean(np.asarray(entry) <= 3)), 4) if entry else None,
        "init_ms": summary(init_ms, ("median", "p95")),
        # fresh fits not tracked on: cut by the image's edge, away from the arm's hand end, on a
        # piece (a fit without a hand in view is not counted over 25 mm: it is no wrong pose of one)
        "init_held_back": held,
        # tracked estimates dropped by the whole-frame check: on a region it rejects, on a piece
        # (an estimate without a hand in view counts as more than 25 mm off: it was no hand); None
        # for a tracker that checks in idle()
        "dropped_by_check": None if deferred else dropped,
        "ms_per_frame": summary([r.ms for r in tracking], ("median", "p95")),
        # each sequence's mean over its tracked frames, in the source's order (sequences never
        # tracked left out): how much one sequence moves the suite's figure
        "keypoint_error_mm_by_sequence": [round(float(np.mean(v)), 2) for v in by_seq.values()],
    }
    return out, records


def evaluate_segmentation(frames: Iterable[Frame], segmenter: Callable, label_names: dict[int, str],
                          hand_label: int, far_palm_mm: float = 80.0, on_frame: Callable | None = None) -> dict:
    """The hand's segmentation alone, apart from the fit: what the search of a lost hand starts
    from (``segmenter(frame, far=True)``, as ``HandTracker`` calls it then). Frames need a
    renderer's per-pixel labels in ``meta["label"]`` (an (H, W) image like the depth's;
    ``label_names``: label -> name; ``hand_label``: the tracked hand's) and their ground truth
    (the true keypoints, camera frame, metres; ``visible``: the frame counts as showing the hand).

    Figures over the frames with the hand: the share given a hand (``hand_given``); the share whose
    region covers at least half of the hand's pixels that have depth (``hand_found``); the share
    whose region is mostly (over half its pixels) each label's (``mostly``; "head" is the face
    taken for the hand, "arm" a region that holds the hand but more of its forearm, or the forearm
    alone; "mixed" a region no label holds half of; the shares sum to ``hand_given``). Over the
    frames given a hand: the share of the hand's pixels with depth that the region covers, and how
    far the region's palm centre, where the search places its hypotheses, lies from the true one
    (mm; beyond ``far_palm_mm`` it is off the palm: on the forearm or elsewhere). Frames not
    counted as showing the hand: those with no pixel of it given a hand (a false hand), and apart,
    those with part of it in view (entering or leaving: a region there is no error). The
    segmentation's milliseconds. A frame without labels or ground truth, or a segmenter's hand
    without a mask like the labels' or a palm centre, is an ``InputError`` naming the frame.
    ``on_frame(frame, segmentation, palm_mm)``: called for each frame with the hand given one (to
    keep the worst for a picture)."""
    from tracker.errors import InputError

    with_hand = given = found = 0
    nohand = nohand_given = partial = partial_given = 0
    mostly: dict[str, int] = dict.fromkeys(label_names.values(), 0)
    mostly["mixed"] = 0
    covered, palm_mm, ms = [], [], []
    for fr in frames:
        label, gt = fr.meta.get("label"), fr.groundtruth
        if label is None:
            raise InputError(f"frame {fr.index}: no per-pixel labels (meta['label']) to judge a segmentation by")
        if gt is None:
            raise InputError(f"frame {fr.index}: no ground truth to judge a segmentation by")
        t = time.perf_counter()
        seg = segmenter(fr, far=True)
        ms.append((time.perf_counter() - t) * 1000)
        hand_px = (label == hand_label) & (fr.depth > 0)  # a pixel without depth cannot be segmented
        is_hand = seg.status == "hand"
        if is_hand and (seg.mask is None or np.shape(seg.mask) != np.shape(label) or not np.any(seg.mask)
                        or seg.palm_center is None):
            raise InputError(f"frame {fr.index}: the segmenter's hand needs a non-empty mask of the labels' "
                             f"shape {np.shape(label)} and a palm centre")
        if not gt.visible:
            if hand_px.any():
                partial += 1
                partial_given += is_hand
            else:
                nohand += 1
                nohand_given += is_hand
            continue
        with_hand += 1
        if not is_hand:
            continue
        given += 1
        inside = label[seg.mask]
        codes, counts = np.unique(inside, return_counts=True)
        top = int(np.argmax(counts))
        name = label_names.get(int(codes[top]))
        mostly[name if name is not None and counts[top] > 0.5 * len(inside) else "mixed"] += 1
        covered.append(float((hand_px & seg.mask).sum()) / max(int(hand_px.sum()), 1))
        found += covered[-1] >= 0.5
        palm_mm.append(float(np.linalg.norm(seg.palm_center - palm_centre(gt.keypoints_m))) * 1000)
        if on_frame is not None:
            on_frame(fr, seg, palm_mm[-1])
    palm = np.asarray(palm_mm)
    return {
        "frames_with_hand": with_hand,
        "hand_given": round(given / max(with_hand, 1), 4),
        "hand_found": round(found / max(with_hand, 1), 4),
        "mostly": {k: round(v / max(with_hand, 1), 4) for k, v in mostly.items()},
        "hand_pixels_covered": summary(covered, ("mean", "p5")),  # of the frames given a hand
        "palm_centre_error_mm": summary(palm_mm, ("median", "p95")),
        "palm_centre_far_mm": far_palm_mm,
        "palm_centre_far": round(float(np.mean(palm > far_palm_mm)), 4) if len(palm) else None,
        "no_hand_frames": nohand, "no_hand_frames_given_a_hand": nohand_given,
        "partial_hand_frames": partial, "partial_hand_frames_given_a_hand": partial_given,
        "segment_ms": summary(ms, ("median", "p95")),
    }


def _sequences(frames: Iterable[Frame]):
    """The frames in runs of one ``meta["sequence"]`` each (None: all one sequence), one run at a
    time (a held-out suite's frames hold megabytes each: never all of them at once)."""
    from itertools import groupby

    for _, run in groupby(frames, key=lambda fr: fr.meta.get("sequence")):
        yield list(run)


def _shows_hand(fr: Frame) -> bool:
    gt = fr.groundtruth
    return gt is not None and bool(gt.visible) and gt.keypoints_m is not None


def _run_after(tracker: HandTracker, seq_frames: list, first: int, start: int) -> list[EvalRecord]:
    """``tracker`` stepped over ``seq_frames[first:]``; the records (status, keypoint errors in mm,
    None without an estimate) of the frames after ``start`` that show the hand."""
    out = []
    for k in range(first, len(seq_frames)):
        fr = seq_frames[k]
        st = tracker.step(fr)
        _idle(tracker)  # as a pipeline does after publishing
        if k <= start or not _shows_hand(fr):
            continue
        kerr = None if st.keypoints_m is None else np.linalg.norm(st.keypoints_m - fr.groundtruth.keypoints_m, axis=1) * 1000
        out.append(EvalRecord(fr.index, st.status, True, kerr, None, 0.0))
    return out


def evaluate_from_truth(frames: Iterable[Frame], make_tracker: Callable[[], HandTracker],
                        skip: float = 0.25) -> dict:
    """What tracking alone loses: each sequence (``frame.meta["sequence"]``) is started at the
    truth, past its first ``skip`` (0 <= skip < 1) of the frames with the hand (the entry), and
    tracked on as a user's session would be (monitor and re-initialisation included). The start is
    the keypoint fit of the true keypoints (``keypoint_fit.fit_keypoints``, the size fitted too, at
    the tracker's size limits); that fit's error on the frames after the start is ``ik_floor_mm``
    (the keypoint fit's own error: an upper bound on the nearest the model comes), on the start
    frame ``start_fit_mm``. Figures over the frames after the start that show the hand: the
    keypoint error (mm) of every estimate, whatever its status, and per quarter of each sequence's
    frames (the drift; the mean of the sequences' quarters), the share reported tracking and, of
    those, more than 25 mm off; of the sequences whose status ever leaves ``tracking``, how many
    frames with the hand it kept before (``frames_until_first_loss``), and how many never do.
    ``cold_start``: the same frames' figures from a cold start (a tracker of its own through the
    whole sequence), so that the two compare on the same frames. Sequences with fewer than 4
    frames with the hand after the start are left out (logged)."""
    from dataclasses import replace

    from tracker.errors import InputError, is_length
    from tracker.fit.keypoint_fit import fit_keypoints

    if not (is_length(skip) and skip < 1.0):
        raise InputError(f"evaluate_from_truth: skip must be a share in [0, 1), got {skip!r}")
    truth_records, cold_records, floor, start_fit, quarters, until_lost = [], [], [], [], [[], [], [], []], []
    never_lost = used = 0
    for seq_frames in _sequences(frames):
        with_hand = [k for k, fr in enumerate(seq_frames) if _shows_hand(fr)]
        start = with_hand[int(skip * len(with_hand))] if with_hand else 0
        after = [k for k in with_hand if k > start]
        if len(after) < 4:
            log.info("from the truth: sequence %s left out (%d frames with the hand after the start)",
                     seq_frames[0].meta.get("sequence"), len(after))
            continue
        used += 1
        tracker = make_tracker()
        truth = np.stack([seq_frames[k].groundtruth.keypoints_m for k in [start] + after])
        fit = fit_keypoints(truth, shape=tracker.base_shape, side=tracker.config.side, fit_wrist=True)
        scale = float(np.clip(fit.scale, *tracker.config.scale_range))
        if scale != fit.scale:  # a hand beyond the tracker's size limits: fitted again at the limit
            shape = replace(tracker.base_shape, scale=tracker.base_shape.scale * scale)
            fit = fit_keypoints(truth, shape=shape, side=tracker.config.side, fit_wrist=True, fit_scale=False)
        tracker.start_at(fit.theta[0], scale)
        fit_err = [float(np.linalg.norm(tracker.model.keypoints(th) - kp, axis=1).mean()) * 1000
                   for th, kp in zip(fit.theta, truth)]
        start_fit.append(fit_err[0])
        floor.extend(fit_err[1:])
        records = _run_after(tracker, seq_frames, start + 1, start)
        truth_records += records
        # the same frames from a cold start (a tracker of its own through the whole sequence)
        cold_records += _run_after(make_tracker(), seq_frames, 0, start)
        # a tracked state always has an estimate: the records before the first other status are
        # the frames with the hand tracked before it
        lost_at = next((i for i, r in enumerate(records) if r.status != "tracking"), None)
        if lost_at is None:
            never_lost += 1
        else:
            until_lost.append(lost_at)
        seq_err = [float(r.keypoint_error_mm.mean()) for r in records if r.keypoint_error_mm is not None]
        for q, part in enumerate(np.array_split(np.asarray(seq_err), 4)):
            if part.size:
                quarters[q].append(float(part.mean()))

    def figures(records: list[EvalRecord]) -> tuple[list, list]:
        """The records with an estimate, and the mean errors of those reported tracking."""
        with_estimate = [r for r in records if r.keypoint_error_mm is not None]
        return with_estimate, [float(r.keypoint_error_mm.mean()) for r in with_estimate if r.status == "tracking"]

    estimated, tracked = figures(truth_records)
    kp, tips = _keypoint_errors(estimated)
    cold_estimated, cold_tracked = figures(cold_records)
    shown = len(truth_records)
    return {
        "sequences": used, "frames": shown,
        "ik_floor_mm": summary(floor, ("mean",)),
        "start_fit_mm": summary(start_fit, ("mean", "max")),
        "keypoint_error_mm": summary(kp, ("mean", "p95")),
        "fingertip_error_mm": summary(tips, ("mean", "p95")),
        "error_by_quarter_mm": [round(float(np.mean(q)), 2) if q else None for q in quarters],
        "tracking_fraction": round(len(tracked) / max(shown, 1), 4),
        "tracking_over_25mm": round(float(np.mean(np.asarray(tracked) > 25)), 4) if tracked else None,
        "frames_until_first_loss": summary(until_lost, ("n", "median", "min")),
        "sequences_never_lost": never_lost,
        # the same frames from a cold start: the mean keypoint error of every estimate, the share
        # of the frames reported tracking and, of those, more than 25 mm off
        "cold_start": {"keypoint_error_mm": summary([float(r.keypoint_error_mm.mean()) for r in cold_estimated],
                                                    ("mean",)),
                       "tracking_fraction": round(len(cold_tracked) / max(shown, 1), 4),
                       "tracking_over_25mm": (round(float(np.mean(np.asarray(cold_tracked) > 25)), 4)
                                              if cold_tracked else None)},
    }
