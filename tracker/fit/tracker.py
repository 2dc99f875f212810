"""The model-based hand tracker: frames → HandState, warm-started frame to frame.

Per frame: target points (the full segmentation when lost; a fast crop around the last estimate
while tracking) → closest points on the model (round cones, front faces) → damped least squares
on the data term plus temporal and pose-prior terms → a tracking monitor (residual, fraction of
unexplained points) that reports ``tracking`` / ``lost`` / ``init`` and re-initialises when lost.
Initialisation (paper §IV): hypotheses of the hand's orientation from the principal axes of the
points, each aligned by rigid ICP with Horn's closed-form quaternion fit between target and
effector (model) points, then refined by the full IK; the lowest energy wins. The hand's overall
size is calibrated online during the first frames (one Gauss-Newton step on the scale per frame).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

import numpy as np

from tracker.fit.correspondences import CapsuleSet
from tracker.fit.energies import (CollisionTerm, DataTerm, PostureTerm, QuadraticPrior, Silhouette, SilhouetteTerm,
                       posture_weights)
from tracker.errors import InputError, is_count, is_length
from tracker.frame import Frame
from tracker.model.hand_model import N_PARAMS, N_POSE, HandModel, HandShape, palm_centre
from tracker.hand_state import HandState
from tracker.fit.monitor import FreeSpaceConfig, fingers_in_free_space
from tracker.fit.rigid_icp import rigid_icp_batch
from tracker.model.postures import GESTURES
from tracker.model.rotations import exp_so3, log_so3, perpendicular
from tracker.stats import evenly
from tracker.fit.segmentation import HandSegmenter, SegmentationConfig, window_candidates
from tracker.fit.solver import DampedLeastSquares, SolverConfig

log = logging.getLogger(__name__)

#: the reasons of a fresh fit that fitted but is not tracked on (status ``init``; the next frame
#: initialises again): cut by the image's edge, or its palm away from the hand's end of the arm
HELD_AT_IMAGE_EDGE = "the fit reaches the image's edge: not tracked on, the next frame initialises again"
HELD_OFF_ARM_END = ("the fit's palm lies away from the hand's end of the arm: not tracked on, the next frame "
                    "initialises again")
HELD_ON_A_PIECE = ("the hand found is a piece of a longer structure (such as an arm where it meets the "
                   "shoulder): not tracked on, the next frame initialises again")

#: the reasons of an estimate dropped by the whole-frame check: on a region it rejects (followed by
#: the segmentation's reason), on a piece of a longer structure. Only the inline check reports them;
#: in ``idle()`` (``defer_verify``) the frame has gone out as tracking and the next initialises
NOT_A_HAND = "the tracked region is not a hand"
LOST_ON_A_PIECE = "the tracked region is a piece of a longer structure (such as an arm where it meets the shoulder)"

FOREARM_BONE = 0  # the model's bone 0 is the forearm stub (tracker.model.hand_model)
#: metres behind an estimate's deepest cone end (an axis) that its hand's surface may lie: a
#: finger's radius and the depth noise
FAR_WINDOW = 0.02


@dataclass(frozen=True)
class TrackerConfig:
    max_points: int = 220  # target points per frame (subsampled evenly)
    iterations: int = 4  # DLS iterations per tracked frame
    init_iterations: int = 5  # the race's winner's last iterations
    icp_iterations: int = 3  # rigid Horn-ICP iterations per initial hypothesis
    init_screen_points: int = 120  # target points of the rigid screening of the hypotheses
    init_points: int = 440  # ... and of the race's last round and the winner's last iterations
    init_gestures: tuple = ("open", "fist")  # postures tried at initialisation beside the relaxed one
    # rolls of the palm about the fingers' axis tried at initialisation (8: every 45 degrees; the
    # held-out dev split: palm and back told apart where 2, the third principal axis either way, were not)
    init_rolls: int = 8
    # a blob whose first principal extent is below this times its second is compact: hypotheses with
    # the fingers towards the camera are added
    init_compact: float = 1.6
    # rounds of the initialisation's race: (candidates kept, iterations each); see _initialise
    init_race: tuple = ((8, 4), (4, 6), (2, 8))
    # Metres (at the model's scale 1) of forearm that the initialisation's data term matches points
    # to, instead of the model's 7 cm stub. The segmented hand keeps up to a hand's reach of the
    # arm (``SegmentationConfig.hand_reach``): with the stub alone, a fit explained those points by
    # sliding the palm onto the arm, fingers over a fist (held-out dev gestures: started at the
    # true pose, 30 iterations went 5-16 -> 38-57 mm off), and a correct fit left 18-33% of its
    # points unexplained, which the monitor calls lost. The tracked step still cuts the data at the
    # stub. 0: the stub. 20 cm takes in the 17-20 cm of forearm behind a fist's wrist; 14 cm was
    # better on the dev scenes, worse on motion, and put one dev entry 28 mm off (docs/architecture.md).
    init_forearm_length: float = 0.2
    # With the forearm seen, the segmented palm centre (the point deepest inside the silhouette)
    # often lies back on the arm (held-out dev gestures with the arm in view: a third of the
    # frames more than 5 cm off, most 8-10 cm back), and every hypothesis started there. Each
    # posture's hypotheses are then also placed with its farthest keypoint (a fingertip, a fist's
    # knuckle) at the data's end along the fingers' axis, when that moves them by more than this
    # (metres; 0: off).
    init_end_shift: float = 0.03
    # Initial poses looked up in a table of rendered hands (tracker.fit.proposals): how many join
    # the hypotheses, and how many of them are sure of a place in the race's first round (the
    # held-out dev split, 16 sequences a suite: gestures 38 -> 27 mm, scenes 26 -> 18 mm, motion
    # 25 -> 24 mm; none sure of a place: motion 29 mm; the test split, not tuned on: gestures
    # 36 -> 18 mm, scenes 30 -> 24 mm, motion 20 -> 17 mm; measured before the size calibration's
    # fix, _calibrate_scale, and not measured since: no benchmark line compares with and without). 0: off.
    init_proposals: int = 6
    init_proposal_slots: int = 2
    init_proposal_table: str | None = None  # None: the shipped table
    # Pull of the posture towards the last frame (energy per rad²). Off by default: at 30 Hz real
    # hands move fast enough that it lags (benchmark: mean keypoint error 3.5 mm without, 6 mm at
    # 2e-5); smoothing for the robot is the retargeter's low-pass filter.
    temporal_weight: float = 0.0
    prior_weight: float = 2e-7  # pull towards a relaxed posture
    roi_margin: float = 0.05  # metres around the last estimate where target points are looked for
    depth_margin: float = 0.08  # metres in front of / behind the last estimate
    cull_distance: float = 0.04  # metres: points this far from the last estimate are not the hand
    lost_residual_mm: float = 9.0  # RMS point-to-model distance above which the hand is lost
    outlier_mm: float = 15.0
    # fraction of points further than outlier_mm above which the fit is not tracking: a correct fit
    # leaves almost none (held-out dev split: p99 0.8% of the check points); a finger of the data
    # left unexplained, or the model on a head, leaves several. Held-out dev split, against the
    # former 0.3: frames tracked more than 80 mm off, gestures 9.8% -> 2.2%, scenes 7.0% -> 1.0%.
    # Tighter (0.02-0.03) rejected half of the real SR305 frames' fits (real fingers beyond the
    # model's tips) and lost more of the frames while a hand enters; the synthetic benchmark is
    # the same at every setting.
    lost_outlier_fraction: float = 0.05
    # ... of the whole frame's segmented hand, whose cut (a sphere around its palm centre) takes in
    # more than the model covers, at the periodic whole-frame check
    explained_fraction: float = 0.3
    # metres between the segmented palm centre and the estimate's palm beyond which the estimate
    # does not explain the frame's hand (the segmentation's centre is the point deepest inside the
    # silhouette: p95 3-5 cm from the palm keypoints on correct fits of the held-out dev split, up
    # to 9 cm on the synthetic benchmark with the forearm in view; an estimate on the forearm's
    # end lies 20 cm or more from the hand)
    palm_offset: float = 0.13
    check_points: int = 120  # candidate points (before culling) the monitor checks the fit on
    point_to_point: float = 0.0  # weight of point-to-point rows beside point-to-plane while tracking
    init_point_to_point: float = 0.1  # ... and at initialisation, where the start is far (stabilises sliding)
    verify_every: int = 10  # frames between checks of the estimate against the whole frame (0: never)
    defer_verify: bool = False  # leave the check to ``idle()`` (a pipeline calls it after publishing)
    # While tracking, every so many tracked frames the initialisation's whole search runs again on
    # the frame, and its winner replaces the estimate when its energy is lower by ``rerace_margin``
    # (a share) and it has no finger in free space: a wrong posture that lies on the data is left.
    # Wrong fits called tracking are mostly whole stretches in a wrong basin whose right one has a
    # half to a fifth of the energy (held-out dev, at wrong initialisations: the truth's keypoint
    # fit refined on the same terms lower in 80% of them), which a later frame's search finds more
    # often. Held-out dev split, 40 sequences a suite, mean keypoint error (share of tracked frames
    # over 25 mm): gestures 17.2 -> 16.1 mm (9.9 -> 6.1%), motion 13.7 -> 12.7 (9.9 -> 6.4%),
    # scenes 19.0 -> 18.8 (10.8 -> 8.7%); every 5 frames no better. It costs an initialisation
    # (40-60 ms) on those frames: with ``defer_verify`` (live sessions) it runs in ``idle()``, in
    # pieces (``idle_pieces``). 0: off.
    rerace_every: int = 10
    rerace_margin: float = 0.15
    # Pieces of the deferred search again (``defer_verify``) per ``idle()`` call: it goes on at the
    # next call (the size calibration waits meanwhile: the search's terms are on the model it
    # started with). Its four pieces (the frame's segmentation, the hypotheses' ranking, the race,
    # the choice on the latest frame) take 10-20 ms each on this project's 2-core machine, which
    # leaves a 30 Hz frame's period to a 3 ms tracked step and the command; the whole search (45-60
    # ms) would hold up the next frame. Counted in pieces, not milliseconds, so that a recording
    # tracked again (``teleop replay --retrack``) gives the session's results. A search that starts
    # on a frame of the deferred check takes the check's segmentation. 0: the whole search at one call. With ``defer_verify`` the caller must
    # call ``idle()`` after each frame (a search never run keeps the size calibration waiting).
    idle_pieces: int = 1
    # The tracked step after fresh fits starts from the last one moved on by its root's velocity
    # (translation and rotation between the last two fresh fits): a hand entering the view moves
    # 5-9 cm a frame, beyond the crop's margin around a pose left where it was, so each frame had
    # initialised afresh. This share of the velocity is applied (0: off), between fits at most
    # ``predict_gap_s`` apart; a step beyond ``predict_max_m`` / ``predict_max_rad`` is a search
    # that settled elsewhere, not motion: none then.
    # Measured between fresh fits only: on tracked frames it was worse (docs/architecture.md).
    predict_gain: float = 1.0
    predict_gap_s: float = 0.1
    predict_max_m: float = 0.15
    predict_max_rad: float = 0.25
    # A fresh fit whose keypoints reach within this many pixels of the image's edge (a hand
    # entering the view, only partly seen) is reported but not tracked on: the next frame
    # initialises again. 0: off.
    init_border_px: int = 5
    # A fresh fit whose palm lies more than this (metres) from the segmentation's arm-axis palm
    # centre (``Segmentation.axis_center``: the hand's end of a long component by its outline,
    # ``SegmentationConfig.check_axis_length``, else the segmented palm centre) is reported but
    # not tracked on (nor taken as evidence for the velocity or the size): the next frame
    # initialises again. It catches fits on the forearm's far end, the elbow, where the default
    # palm centre lay too. The fits it holds back are mostly wrong (held-out dev: 21 of 25 more
    # than 80 mm off; test: 16 of 25); the suites' totals move both ways (dev gestures 16.1 ->
    # 15.4 mm, scenes 18.75 -> 18.37; test scenes 52.3 -> 53.6 mm; docs/architecture.md). 0: off.
    init_axis_offset: float = 0.10
    min_points: int = 60
    silhouette_weight: float = 0.5  # the 2-D model-to-data term, relative to the data term
    collision_weight: float = 0.05  # fingers must not interpenetrate (energy per m² of penetration)
    calibrate_scale: bool = True
    scale_frames: int = 45  # fits of online size calibration per sequence (from the first; reset() starts again at 1)
    scale_range: tuple = (0.8, 1.25)
    side: str = "right"
    # Synergies (paper §V and beyond): "full" (28-DoF), "pc" (6 + l PC space, eq. 11) or
    # "hierarchical" (PC space first, then full DoF under a synergy prior).
    # The default: on the synthetic benchmark it has lower fingertip and p95 errors than full DoF
    # and keeps postures plausible on incomplete data (docs/architecture.md).
    mode: str = "hierarchical"
    synergies: str | None = None  # basis file; None: the shipped default
    pcs: int = 6
    pc_only_iterations: int = 3  # iterations per tracked frame in "pc" mode (the 6 + l system converges sooner)
    pc_iterations: int = 2  # PC-space iterations (the first stage of "hierarchical")
    refine_iterations: int = 2  # full-DoF iterations of the second stage of "hierarchical"
    synergy_prior_weight: float = 5e-8  # energy per (rad² / eigenvalue) outside the PC subspace
    synergy_floor: float = 0.0076  # rad² added to each eigenvalue of the prior, (5 deg)²
    # The fit must not put a finger where the depth image shows free space (tracker.fit.monitor):
    # such a fit is not ``tracking``, and initialisation prefers hypotheses without one. None: off.
    free_space: FreeSpaceConfig | None = FreeSpaceConfig()


def _check_config(cfg: TrackerConfig, shape: HandShape) -> None:
    """An InputError (a ValueError) naming the field for a setting the tracker cannot work with (it
    would fail later, on some frame, with an IndexError or a division by zero, or silently do
    nothing); the command line prints it as a message."""
    def bad(field: str, want: str) -> None:
        raise InputError(f"TrackerConfig.{field} must be {want}, got {getattr(cfg, field)!r}")

    for f in ("max_points", "init_screen_points", "init_points", "check_points", "min_points", "init_rolls"):
        if not is_count(getattr(cfg, f)) or getattr(cfg, f) < 1:
            bad(f, "an integer >= 1")
    for f in ("iterations", "init_iterations", "icp_iterations", "scale_frames", "verify_every", "pc_iterations",
              "refine_iterations", "pc_only_iterations", "rerace_every", "idle_pieces", "init_proposals", "init_proposal_slots",
              "init_border_px"):
        if not is_count(getattr(cfg, f)) or getattr(cfg, f) < 0:
            bad(f, "an integer >= 0")
    race = cfg.init_race
    if not race or any(len(r) != 2 or not (is_count(r[0]) and is_count(r[1])) or r[0] < 1 or r[1] < 0 for r in race):
        bad("init_race", "one or more (candidates kept >= 1, iterations >= 0) pairs of integers")
    unknown = [g for g in cfg.init_gestures if g not in GESTURES]
    if unknown:
        bad("init_gestures", f"names of gestures ({', '.join(sorted(GESTURES))})")
    for f in ("lost_outlier_fraction", "explained_fraction"):
        if not 0.0 < getattr(cfg, f) <= 1.0:
            bad(f, "in (0, 1]")
    if not 0.0 <= cfg.rerace_margin < 1.0:
        bad("rerace_margin", "in [0, 1)")
    if not cfg.init_compact >= 0:  # 0: never compact (no hypotheses towards the camera)
        bad("init_compact", ">= 0")
    for f in ("palm_offset", "lost_residual_mm", "outlier_mm", "roi_margin", "depth_margin", "cull_distance",
              "predict_gap_s"):
        if not getattr(cfg, f) > 0:
            bad(f, "> 0")
    for f in ("predict_gain", "predict_max_m", "predict_max_rad"):
        if not getattr(cfg, f) >= 0:
            bad(f, ">= 0")
    for f in ("init_end_shift", "init_axis_offset"):
        if not is_length(getattr(cfg, f)):
            bad(f, "a finite length in metres >= 0 (0: off)")
    L = cfg.init_forearm_length
    if not (is_length(L) and (L == 0 or L >= shape.forearm_length)):
        bad("init_forearm_length", f"0 (the model's stub) or a length in metres at least the stub's ({shape.forearm_length})")
    lo, hi = cfg.scale_range
    if not 0.0 < lo <= 1.0 <= hi:
        bad("scale_range", "(low, high) with 0 < low <= 1 <= high")
    if cfg.side not in ("right", "left"):
        bad("side", "right or left")


BEHIND_M = 0.10  # metres: see HandTracker._behind


def _total(ms: dict) -> float:
    """The frame's milliseconds: its stages' (an earlier stage's "total" of the same frame left out)."""
    return float(sum(v for k, v in ms.items() if k != "total"))


def moved_on(theta: np.ndarray, then: np.ndarray, now: np.ndarray) -> np.ndarray:
    """θ (28,) moved by the root's rigid motion from the pose ``then`` to the pose ``now`` (both θ,
    camera frame: x_cam = R x + t), its posture kept: R' = R_d R, t' = R_d (t - t_then) + t_now
    with R_d = R_now R_thenᵀ."""
    R_d = exp_so3(now[3:6]) @ exp_so3(then[3:6]).T
    out = np.array(theta, dtype=float)
    out[3:6] = log_so3(R_d @ exp_so3(theta[3:6]))
    out[0:3] = R_d @ (theta[0:3] - then[0:3]) + now[0:3]
    return out


def _drive(steps):
    """Run a generator of work in pieces (``HandTracker._search_steps``) to its end: its return value."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


class HandTracker:
    """Stateful per-sequence tracker (holds the warm start, the size calibration, the status)."""

    def __init__(self, shape: HandShape | None = None, config: TrackerConfig | None = None,
                 segmentation: SegmentationConfig | None = None, solver: SolverConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.base_shape = shape or HandShape()
        self.segmenter = HandSegmenter(segmentation)
        self.proposals = None
        _check_config(self.config, self.base_shape)
        if self.config.init_proposals > 0:
            from tracker.fit.proposals import DEFAULT_TABLE, ProposalTable

            self.proposals = ProposalTable.load(self.config.init_proposal_table or DEFAULT_TABLE)
        self.solver_config = solver or SolverConfig()
        self.scale = 1.0
        if self.config.mode not in ("full", "pc", "hierarchical"):
            raise ValueError(f"tracker mode must be full, pc or hierarchical, got {self.config.mode!r}")
        self.basis = None
        if self.config.mode != "full":
            from tracker.fit.synergies import SynergyBasis, default_basis_path

            self.basis = SynergyBasis.load(self.config.synergies or default_basis_path()).with_pcs(self.config.pcs)
            self._M = self.basis.M.view()
            self._M.setflags(write=False)  # posture terms cache their reduced form per basis
            self._prior = QuadraticPrior(self.basis.prior_matrix(self.config.synergy_prior_weight,
                                                                 self.config.synergy_floor), self.basis.offset)
            # λ² in α-space (6 pose + l PCs), the same every solve
            self._pc_damping = np.concatenate([np.full(N_POSE, self.solver_config.damping_pose),
                                               np.full(self.basis.pcs, self.solver_config.damping_posture)])
        self._set_model(1.0)
        self.rest_posture = np.clip(GESTURES["relaxed"], self.model.lower[N_POSE:], self.model.upper[N_POSE:])
        self.reset()

    # ------------------------------------------------------------------ state
    def _set_model(self, scale: float) -> None:
        self.scale = scale
        self.model = HandModel(replace(self.base_shape, scale=self.base_shape.scale * scale), self.config.side)
        self.capsules = CapsuleSet(self.model)
        self._hand_cones = self.capsules.bone != FOREARM_BONE  # all but the forearm stub
        L = self.config.init_forearm_length
        self._init_capsules = CapsuleSet(self.model, forearm_length=L) if L > 0 else self.capsules
        self.solver = DampedLeastSquares(self.model, self.solver_config)
        # terms that do not depend on the frame, built once per model (each evaluation relinearises them)
        self._collision = CollisionTerm(self.capsules, self.config.collision_weight)

    def reset(self) -> None:
        """Forget the sequence: the next frame initialises."""
        self.theta: np.ndarray | None = None
        self.tracking = False
        # The size is the sequence's (one person): calibrated over its first ``scale_frames``
        # fits, not again after each re-initialisation (each fresh window had started from the
        # last one's drift: four passes of a held-out sequence with the hand leaving between them
        # crept 1.04 -> 1.21).
        self._scale_steps = 0
        if self.scale != 1.0:
            self._set_model(1.0)
        self._frame_count = 0
        self._far_track = False  # the estimate comes from the farther look's hand (``_initialise``)
        #: the target points (N, 3), camera frame, metres, that the last step fitted (for logging)
        self.last_points: np.ndarray | None = None
        self._pending_verify = None
        # the deferred check found the estimate away from the segmented hand: the next frame
        # searches first, and tracks on from the estimate when the search's fit is no
        # replacement (``_replacement``, ``_step``)
        self._disputed = False
        self._rerace_job = None  # the deferred search again in progress (``idle()``)
        self._frame_seg = None  # (frame, its whole-frame segmentation) within one ``idle()`` call
        self._latest_frame: Frame | None = None  # the last frame stepped (the deferred search decides on it)
        self.last_idle_ms = 0.0
        self.reraces = self.rerace_switches = 0
        self._forget_motion()

    def start_at(self, theta: np.ndarray, scale: float | None = None) -> None:
        """Start a sequence at a known pose: θ (28,: the root in the camera frame of the frames to
        come, metres and a rotation vector, then the posture in radians, clipped to the joint
        limits) and the hand's size (the model's scale; None: the current one). Like ``reset()``,
        the sequence before is forgotten (a deferred check, the motion, the size calibration's
        count: it calibrates on from ``scale`` as from a fresh fit); the next frame is a tracked
        step, not an initialisation. A refused θ or scale changes nothing."""
        try:
            theta = np.asarray(theta, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"HandTracker.start_at: theta must be {N_PARAMS} numbers, got {type(theta).__name__}") from None
        if theta.shape != (N_PARAMS,):
            raise InputError(f"HandTracker.start_at: theta must be {N_PARAMS} numbers, got shape {theta.shape}")
        if not np.all(np.isfinite(theta)):
            raise InputError(f"HandTracker.start_at: theta must be {N_PARAMS} finite numbers, got NaN or inf")
        lo, hi = self.config.scale_range
        if scale is not None and not (is_length(scale) and lo <= scale <= hi):
            raise InputError(f"HandTracker.start_at: scale must be a number in the tracker's scale_range "
                             f"[{lo}, {hi}], got {scale!r}")
        size = self.scale if scale is None else float(scale)
        self.reset()
        if size != self.scale:
            self._set_model(size)
        self.theta = self.model.clamp(theta)
        self.tracking = True

    # ------------------------------------------------------------------ per frame
    def step(self, frame: Frame) -> HandState:
        """One frame → its hand state (the camera frame of ``frame``, metres)."""
        state = self._step(frame)
        self._latest_frame = frame
        if state.status != "tracking":
            self._rerace_job = None  # the estimate it would have corrected is gone
        every = self.config.rerace_every
        # (not on a frame whose disputed check has just run the same search and kept the estimate)
        if every > 0 and state.status == "tracking" and self._frame_count % every == 0 and "init" not in state.ms:
            if self.config.defer_verify:
                # off the latency-critical path, like the deferred check: ``idle()`` runs it, in
                # ``idle_pieces`` at a time (one search at once: a due one is skipped meanwhile)
                if self._rerace_job is None:
                    self._rerace_job = self._rerace_steps(frame, self.theta.copy())
                return state
            t = time.perf_counter()
            _drive(self._rerace_steps(frame, self.theta.copy()))
            state.ms["rerace"] = (time.perf_counter() - t) * 1000
            state.ms["total"] = state.ms.get("total", 0.0) + state.ms["rerace"]
        return state

    def _rerace_steps(self, frame: Frame, theta0: np.ndarray):
        """The initialisation's search again on this frame (a generator: ``_search_steps``); its
        winner replaces the estimate when it explains the frame clearly better (``rerace_margin``,
        both refined on the same terms), does not lie behind it and explains the depth around
        itself (``_beats``: no finger in free space either; the estimate has none, it was reported
        ``tracking``). This frame's state stays the tracked one.

        When frames were tracked while the search ran (``idle()``), a winner chosen on the search's
        frame is moved on by the estimate's own motion since then (its root's rigid motion, its own
        posture) and taken only when, both refined on the latest frame's initialisation terms, it
        explains that frame no worse than the estimate. (Moved on and taken unchecked, the winners
        of hands that kept moving were worse: held-out dev motion, 40 sequences, 13.7 -> 14.6 mm;
        chosen on the latest frame alone, with the margin, gestures gained less: 16.3 against 15.7.)
        ``theta0``: the estimate on ``frame``."""
        # the deferred check's segmentation of this frame, when it ran in the same idle() call
        # (the same call as this, not looking far): not a second whole-frame segmentation
        done = self._frame_seg
        seg = done[1] if done is not None and done[0] is frame else self.segmenter(frame)
        if not self._evidence(seg):
            return
        self.reraces += 1
        yield
        res, _, terms = yield from self._search_steps(frame, seg)
        # the choice on the search's frame, both refined on its terms
        cur = self._continue(theta0, terms, self.config.init_iterations)
        if not self._beats(res, cur, frame, self.config.rerace_margin):
            return
        latest = self._latest_frame
        if latest is not frame:
            yield
            latest = self._latest_frame  # the frame the estimate is now on
            seg = self.segmenter(latest)
            if not self._evidence(seg):
                return
            _, terms = self._init_terms(*self._search_data(seg), latest.intrinsics)
            # the estimate moved on since the search's frame: so does the winner, and on the
            # latest frame it must still explain the hand no worse than the estimate
            moved = moved_on(res.theta, theta0, self.theta)
            res = self._continue(self.model.clamp(moved), terms, self.config.init_iterations)
            cur = self._continue(self.theta, terms, self.config.init_iterations)
            if not self._beats(res, cur, latest, 0.0):
                return
        if self._off_the_arm_end(self.model.keypoints(res.theta), seg):
            return  # a winner away from the arm's hand end is no fresh fit's evidence either (_initialise)
        log.debug("frame %d: the search again found a better fit (energy %.3g vs %.3g)", latest.index,
                  res.energy, cur.energy)
        self.theta = res.theta.copy()
        self._forget_motion()  # the switch is no motion
        self.rerace_switches += 1

    def _beats(self, res, cur, frame: Frame, margin: float) -> bool:
        """Whether the search's refined winner ``res`` explains ``frame`` better than the refined
        estimate ``cur`` (solver results on the same terms): an energy lower by the share
        ``margin``, not behind it (``_behind``), and the depth around it explained as a tracked
        estimate's must be, no finger where the depth shows free space (``_explains_surroundings``)."""
        return (res.energy < (1.0 - margin) * cur.energy and not self._behind(res.theta, cur.theta)
                and self._explains_surroundings(frame, res.theta))

    def _behind(self, theta: np.ndarray, other: np.ndarray) -> bool:
        """Whether the palm of θ lies more than ``BEHIND_M`` farther from the camera than
        ``other``'s: a hand reaches in front of the body, its arm and the face (the segmentation's
        rule too: the nearest hand-sized structure first). With the surroundings test alone, fits
        on the body behind a hand held in front of it passed (held-out dev scenes 0-39: 19.3-20.0
        mm, 7.9-8.0% over 25 mm, against 12.3 mm and 5.3% with it)."""
        a = palm_centre(self.model.keypoints(theta))[2]
        b = palm_centre(self.model.keypoints(other))[2]
        return bool(a > b + BEHIND_M)

    def _step(self, frame: Frame) -> HandState:
        ms: dict[str, float] = {}
        t0 = time.perf_counter()
        refused = None  # (segmentation, search result, data) of a disputed search refused on this frame
        if self.tracking and self.theta is not None and self._disputed:
            # the deferred check (``idle()``) found the estimate away from the segmented hand
            self._disputed = False
            seg = self.segmenter(frame, far=True)
            ms["verify"] = (time.perf_counter() - t0) * 1000
            if self._evidence(seg):
                fresh, refused = self._replacement(frame, seg, ms)
                if fresh is not None:
                    self.last_points = seg.points
                    return fresh
            t0 = time.perf_counter()  # the estimate stands: tracked on below
        if self.tracking and self.theta is not None:
            start = self._predicted(frame)
            pts, sil, check = self._points_near_estimate(frame, start)
            self.last_points = pts
            ms["segment"] = (time.perf_counter() - t0) * 1000
            if len(pts) >= self.config.min_points:
                state = self._track(frame, start, pts, sil, check, ms)
                self._frame_count += 1
                verify = self.config.verify_every > 0 and self._frame_count % self.config.verify_every == 0
                if state.status == "tracking" and not verify:
                    return state
                if state.status == "tracking" and self.config.defer_verify:
                    # off the latency-critical path: ``idle()`` checks it before the next frame
                    self._pending_verify = frame
                    return state
                if state.status == "tracking":
                    # Every so many frames, check the estimate against the whole frame's hand: the
                    # crop around the estimate cannot see a hand that moved far away.
                    t1 = time.perf_counter()
                    seg = self.segmenter(frame, far=self._beyond_volume(self.theta))
                    ms["verify"] = (time.perf_counter() - t1) * 1000
                    why = self._dropped(seg)
                    if why:
                        log.debug("frame %d: %s", frame.index, why)
                        return self._lost(frame, why, ms)
                    if self._disputes(seg):
                        log.debug("frame %d: the estimate does not explain the segmented hand", frame.index)
                        fresh, _ = self._replacement(frame, seg, ms)
                        if fresh is not None:
                            self.last_points = seg.points
                            return fresh
                    ms["total"] = _total(ms)  # the check's time too
                    return state
                # lost on this frame: try a fresh initialisation at once
            self.tracking = False
        if refused is not None:
            # the kept estimate was lost after all: the search this frame already ran is its fresh fit
            seg, res, data = refused
            self.last_points = seg.points
            return self._fresh(frame, seg, res, data, ms)
        t1 = time.perf_counter()
        seg = self.segmenter(frame, far=True)
        self.last_points = seg.points
        ms["segment"] = ms.get("segment", 0.0) + (time.perf_counter() - t1) * 1000
        if seg.status != "hand" or len(seg.points) < self.config.min_points:
            return self._lost(frame, seg.reason or "too few hand points", ms)
        return self._initialise(frame, seg, ms)

    def idle(self) -> None:
        """Work that can wait until the result is out (``defer_verify``): the deferred whole-frame
        check on the last frame, then ``idle_pieces`` pieces of the deferred search again
        (``rerace_every``; 0: to its end; it goes on at the next call). A pipeline calls it after
        publishing; when the estimate does not explain the frame's hand, the next frame
        searches first and tracks on from the estimate when the search's fit is no replacement
        (``_replacement``); when the estimate sits on a region the segmentation rejects, or on a
        piece of a longer structure (``_not_a_hand``, ``_on_a_piece``), it is dropped and the next
        frame initialises; when the search again found a better fit, the next frame tracks on from it.
        Its time, milliseconds, is ``last_idle_ms`` (0: nothing to do)."""
        t = time.perf_counter()
        frame, self._pending_verify = self._pending_verify, None
        if not self.tracking or self.theta is None:
            self._rerace_job = None
        if frame is None and self._rerace_job is None:
            self.last_idle_ms = 0.0
            return
        try:
            if frame is not None and self.tracking and self.theta is not None:
                far = self._beyond_volume(self.theta)
                seg = self.segmenter(frame, far=far)
                if not far:  # the segmentation a search again on this frame starts with
                    self._frame_seg = (frame, seg)
                why = self._dropped(seg)
                if why:
                    log.debug("frame %d: %s", frame.index, why)
                    self.tracking = False
                    self._forget_motion()
                elif self._disputes(seg):
                    log.debug("frame %d: the estimate does not explain the segmented hand", frame.index)
                    self._disputed = True  # the next frame searches first (``_step``)
                    self._rerace_job = None  # that search decides instead
            if not self.tracking:
                self._rerace_job = None  # the estimate it would have corrected is gone
            pieces = 0
            while self._rerace_job is not None and (self.config.idle_pieces == 0 or pieces < self.config.idle_pieces):
                try:
                    next(self._rerace_job)
                except StopIteration:
                    self._rerace_job = None
                except Exception:
                    # optional work: a failure of the search must not end the session
                    log.exception("the deferred search again failed; the estimate stands")
                    self._rerace_job = None
                pieces += 1
        finally:
            self._frame_seg = None  # the frame is not kept beyond this call
        self.last_idle_ms = (time.perf_counter() - t) * 1000

    def _evidence(self, seg) -> bool:
        """Whether a whole-frame segmentation is a hand that a search may replace or switch the
        estimate on: ``min_points`` points or more, not a piece of a longer structure
        (``Segmentation.piece``: no fresh fit on one is tracked on)."""
        return seg.status == "hand" and not seg.piece and len(seg.points) >= self.config.min_points

    def _disputes(self, seg) -> bool:
        """Whether the whole-frame segmentation ``seg`` found a hand that the estimate does not
        explain (``_explains``). Not a piece of a longer structure (``Segmentation.piece``): its
        fresh fit is not tracked on, so a piece elsewhere is no reason to drop the estimate (one
        that the estimate lies on is, ``_on_a_piece``)."""
        return (seg.status == "hand" and not seg.piece
                and not self._explains(seg.points, seg.palm_center, seg.axis_center))

    def _dropped(self, seg) -> str:
        """Why the whole-frame check drops the estimate, from the frame's segmentation ``seg``:
        it sits on a region the segmentation rejects (``_not_a_hand``) or on a piece of a longer
        structure (``_on_a_piece``); "" when it stands."""
        if self._not_a_hand(seg):
            return f"{NOT_A_HAND}: {seg.reason}"
        if self._on_a_piece(seg):
            return LOST_ON_A_PIECE
        return ""

    def _on_a_piece(self, seg) -> bool:
        """Whether the whole-frame segmentation's hand is a piece of a longer structure
        (``Segmentation.piece``: no other candidate was a hand's outline) and the estimate is on it
        (``_explains``): a fit that entered on a frame where the piece's outline fell just short of
        the rule (the share that runs on hovers about ``piece_runs_on`` from frame to frame)."""
        return (seg.status == "hand" and seg.piece
                and self._explains(seg.points, seg.palm_center, seg.axis_center, few_points=False))

    def _not_a_hand(self, seg) -> bool:
        """Whether the whole-frame segmentation rejected, as not a hand, the region the estimate is on
        (a head or a forearm's end that an earlier frame's shape let through)."""
        if seg.status == "hand" or seg.palm_center is None:
            return False
        palm = palm_centre(self.model.keypoints(self.theta))
        return bool(np.linalg.norm(palm - seg.palm_center) <= self.config.palm_offset)

    def _explains(self, points: np.ndarray, palm_center: np.ndarray | None = None,
                  axis_center: np.ndarray | None = None, few_points: bool = True) -> bool:
        """Whether the current estimate explains most of these (segmented) hand points, and its
        palm lies where the segmentation found the hand's: near its palm centre (``palm_center``,
        camera frame) or near the arm-axis rule's (``axis_center``, ``Segmentation.axis_center``).
        ``few_points``: the answer when fewer than ``min_points`` of them lie in front of the
        estimate's forearm stub (True, the benefit of the doubt, where explaining keeps an
        estimate; False where it drops one, ``_on_a_piece``)."""
        pose = self.model.forward(self.theta)
        if palm_center is not None:
            # An estimate on the forearm's end, fingers pointing back along the arm, would have the
            # real hand beyond its stub, where the test below does not look. The segmentation's
            # palm centre can lie on the arm itself (a forearm seen wider than a palm seen edge-on):
            # an estimate at the hand's end by the arm-axis rule, the rule a fresh fit is held to
            # (``_off_the_arm_end``), is not dropped for it (held-out dev gestures, 40 sequences:
            # 15.4 -> 13.4 mm, tracked frames over 25 mm 5.7 -> 4.3%; scenes 18.37 -> 18.35 mm;
            # motion the same).
            palm = palm_centre(self.model.keypoints(self.theta))
            near = [c for c in (palm_center, axis_center) if c is not None]
            if min(np.linalg.norm(palm - c) for c in near) > self.config.palm_offset:
                return False
        # the forearm beyond the model's stub is no evidence against the estimate
        q = (points - pose.t) @ pose.M
        points = points[q[:, 0] > -self.model.shape.forearm_length * self.model.shape.scale]
        if len(points) < self.config.min_points:
            return few_points
        sample = self._subsample(points, self.config.check_points)
        d = self.capsules.distances(pose, sample)
        return self._unexplained(d) <= self.config.explained_fraction

    def _deepest(self, A: np.ndarray, B: np.ndarray) -> float:
        """The depth (metres) of the deepest end of the hand's posed cones (A, B: (C, 3) end points,
        camera frame), the forearm stub left out (it points back towards the body)."""
        return float(max(A[self._hand_cones, 2].max(), B[self._hand_cones, 2].max()))

    def _far_limit(self, pose, A: np.ndarray, B: np.ndarray) -> float:
        """The far limit (metres) of the depth window around an estimate (its pose, and its cones'
        end points A, B): the working volume's ``z_max``, or, for a hand that the search's farther
        look found (``SegmentationConfig.z_max_far``) whose palm still lies beyond it
        (``_beyond_volume``), 2 cm behind the deepest end of the hand's cones: its own depth, not
        the person's body behind it. (A hand out there moving away faster than about 2 cm a frame is cut on its far side.)
        A hand inside the volume keeps the volume's limit, even where its fingers reach beyond it
        (held-out test scenes: a window reaching behind such a hand took in the arm and body)."""
        cfg = self.segmenter.config
        if not self._beyond_volume(pose):
            return cfg.z_max
        return float(min(cfg.z_max_far, max(cfg.z_max, self._deepest(A, B) + FAR_WINDOW)))

    def _beyond_volume(self, theta_or_pose) -> bool:
        """Whether the estimate is a hand that the farther look found (``_far_track``) and its palm
        still lies beyond the working volume's far limit: such a hand is tracked in a window that
        reaches it and checked against the same farther look."""
        cfg = self.segmenter.config
        if cfg.z_max_far <= cfg.z_max or not self._far_track:
            return False
        return bool(palm_centre(self.model.keypoints(theta_or_pose))[2] > cfg.z_max)

    def _lost(self, frame: Frame, reason: str, ms: dict) -> HandState:
        self.tracking = False
        self._remember_fit(frame, None, "lost")
        kp = self.model.keypoints(self.theta) if self.theta is not None else None
        ms["total"] = _total(ms)
        return HandState(frame.index, frame.t_ns, "lost", kp, self.theta, None, None, 0, ms, reason, 0, self.scale)

    def _subsample(self, pts: np.ndarray, n: int) -> np.ndarray:
        return evenly(pts, n)

    def _terms(self, data: DataTerm, sil: Silhouette | None, intr, theta_prev: np.ndarray | None) -> list:
        terms = [data] + self._priors(theta_prev)
        if sil is not None and self.config.silhouette_weight > 0:
            terms.append(SilhouetteTerm(sil, self.capsules, intr, self.config.silhouette_weight))
        if self.config.collision_weight > 0:
            terms.append(self._collision)
        return terms

    def _priors(self, theta_prev: np.ndarray | None) -> list[PostureTerm]:
        cfg = self.config
        terms = [PostureTerm(np.concatenate([np.zeros(N_POSE), self.rest_posture]), posture_weights(cfg.prior_weight))]
        if theta_prev is not None and cfg.temporal_weight > 0:
            terms.append(PostureTerm(theta_prev, posture_weights(cfg.temporal_weight)))
        return terms

    def _track(self, frame: Frame, start: np.ndarray, pts: np.ndarray, sil: Silhouette | None,
               check: np.ndarray | None, ms: dict) -> HandState:
        t = time.perf_counter()
        data = DataTerm(pts, self.capsules, point_weight=self.config.point_to_point)
        terms = self._terms(data, sil, frame.intrinsics, self.theta)
        res = self._solve(start, terms, self.config.iterations)
        ms["solve"] = (time.perf_counter() - t) * 1000
        return self._finish(frame, res.theta, data, res.iterations, ms, "tracking", check)

    def _solve(self, theta0: np.ndarray, terms: list, iterations: int, init: bool = False):
        """One frame's solve in the configured space (full DoF, PC space, or PC then full)."""
        cfg = self.config
        if self.basis is None:
            return self.solver.solve(theta0, terms, iterations=iterations)
        # PC space proper (and any initialisation) starts on the subspace; the hierarchical scheme
        # keeps what the last frame's full-DoF refinement found outside it and moves along it first.
        start = self.model.clamp(self.basis.project(theta0)) if (cfg.mode == "pc" or init) else theta0
        if cfg.mode == "pc":
            pc_iters = iterations if init else cfg.pc_only_iterations
        else:
            pc_iters = 10 if init else cfg.pc_iterations
        res = self.solver.solve(start, terms, basis=self._M, basis_damping=self._pc_damping, iterations=pc_iters)
        if cfg.mode == "pc":
            return res
        # hierarchical: free the full 28 DoF, under the synergy prior
        # the first stage left the terms linearised at its result: its energy plus the prior's
        e0 = res.energy + self._prior.energy(self.model, None, res.theta)
        res2 = self.solver.solve(res.theta, terms + [self._prior], energy0=e0,
                                 iterations=iterations if init else cfg.refine_iterations)
        return res2._replace(iterations=res.iterations + res2.iterations, halvings=res.halvings + res2.halvings)

    def _screen(self, theta: np.ndarray, terms: list, iterations: int):
        """A few iterations from a rigidly aligned hypothesis, in PC space when there is a basis
        (orientation and the main synergies together, at a fraction of the full system's cost)."""
        if self.basis is None:
            return self.solver.solve(theta, terms, iterations=iterations)
        return self.solver.solve(self.model.clamp(self.basis.project(theta)), terms, basis=self._M,
                                 basis_damping=self._pc_damping, iterations=iterations)

    def _continue(self, theta: np.ndarray, terms: list, iterations: int):
        """More iterations of the last stage of ``_solve`` from θ (full DoF; PC space; or full DoF
        under the synergy prior)."""
        if self.basis is None:
            return self.solver.solve(theta, terms, iterations=iterations)
        if self.config.mode == "pc":
            return self.solver.solve(theta, terms, basis=self._M, basis_damping=self._pc_damping,
                                     iterations=iterations)
        return self.solver.solve(theta, terms + [self._prior], iterations=iterations)

    def _finish(self, frame: Frame, theta: np.ndarray, data: DataTerm, iterations: int, ms: dict,
                status: str, check: np.ndarray | None = None, held_back: bool = False) -> HandState:
        """The frame's state from a solve's θ: the monitor's verdict (residual, unexplained points,
        fingers in free space), the size calibration's step and the fit remembered for the motion's
        prediction. ``held_back``: a fresh fit found wrong by a check of its own (``_initialise``):
        it neither calibrates the size nor is remembered."""
        cfg = self.config
        t = time.perf_counter()
        pose = self.model.forward(theta)
        corr = data.corr if data.corr is not None else data.update(pose)
        d = np.abs(np.where(corr.valid, corr.distance, cfg.outlier_mm / 1000 * 2))
        inl = d < cfg.outlier_mm / 1000
        residual = float(np.sqrt(np.mean(d[inl] ** 2))) * 1000 if inl.any() else float("inf")
        outliers = 1.0 - float(inl.mean())
        if check is not None and len(check):
            # Unexplained points among all candidates near the last estimate (the data points
            # were culled to those near the model, so they cannot tell that the hand moved away).
            dc = self.capsules.distances(pose, check)
            outliers = max(outliers, self._unexplained(dc))
        if cfg.calibrate_scale and not held_back and self._scale_steps < cfg.scale_frames and (
                self._rerace_job is None or status != "tracking"):
            self._calibrate_scale(theta, data)
            self._scale_steps += 1
        lost = residual > cfg.lost_residual_mm or outliers > cfg.lost_outlier_fraction
        keypoints = self.model.keypoints(theta)
        ghosts = self._ghost_fingers(theta, frame)
        ms["monitor"] = (time.perf_counter() - t) * 1000
        if ghosts and not lost:
            lost = True
            reason = f"model {', '.join(ghosts)} where the depth shows none"
        else:
            reason = f"residual {residual:.1f} mm, {100 * outliers:.0f}% unexplained points"
        if not (lost and status == "tracking"):
            # a lost tracked step is followed at once by an initialisation, which counts from the
            # fit before (a fresh one or not: only two fresh fits give a velocity)
            self._remember_fit(frame, None if lost or held_back else theta, status)
        if lost and status == "tracking":
            self.tracking = False
            ms["total"] = _total(ms)
            return HandState(frame.index, frame.t_ns, "lost", keypoints, theta, None, residual,
                             iterations, ms, reason, len(data.points), self.scale)
        self.theta = theta
        self.tracking = not lost
        ms["total"] = _total(ms)
        alpha = self.basis.to_alpha(theta) if self.basis is not None else None
        return HandState(frame.index, frame.t_ns, status if not lost else "lost", keypoints, theta,
                         alpha, residual, iterations, ms, "" if not lost else f"initialisation did not fit: {reason}",
                         len(data.points), self.scale)

    # ------------------------------------------------------------------ target points while tracking
    def _predicted(self, frame: Frame) -> np.ndarray:
        """The tracked step's start: the last estimate, its root moved on by the velocity between
        the last two fresh fits (``predict_gain`` of it) over the time since the last one. A step
        beyond ``predict_max_m`` or ``predict_max_rad`` is no motion but a search that settled
        elsewhere (another roll, another place): no prediction then."""
        cfg = self.config
        if cfg.predict_gain <= 0 or self._velocity is None or self._last_fit is None:
            return self.theta
        dt = (frame.t_ns - self._last_fit[0]) * 1e-9
        if not 0 < dt <= cfg.predict_gap_s:
            return self.theta
        v, w = self._velocity
        step, turn = cfg.predict_gain * dt * v, cfg.predict_gain * dt * w
        if np.linalg.norm(step) > cfg.predict_max_m or np.linalg.norm(turn) > cfg.predict_max_rad:
            return self.theta
        theta = self.theta.copy()
        theta[0:3] += step
        theta[3:6] = log_so3(exp_so3(turn) @ exp_so3(self.theta[3:6]))
        return theta

    def _forget_motion(self) -> None:
        """No estimate to predict from (a new sequence, or the last estimate found wrong)."""
        self._last_fit: tuple[int, np.ndarray, str] | None = None  # (t_ns, θ[0:6], status) of the last accepted estimate
        self._velocity: tuple[np.ndarray, np.ndarray] | None = None  # root's (m/s, rad/s), camera frame

    def _remember_fit(self, frame: Frame, theta: np.ndarray | None, status: str) -> None:
        """Keep the frame's accepted estimate (None: none, or one found wrong) and, when it and
        the one before are both fresh fits (``init``) at most ``predict_gap_s`` apart, the root's
        velocity between them (camera frame: m/s, and rad/s as a rotation vector of R_t R_{t-1}ᵀ)."""
        last = self._last_fit
        self._last_fit = None if theta is None else (frame.t_ns, theta[0:6].copy(), status)
        self._velocity = None
        # Measured between fresh fits only (a hand entering the view, re-initialised each frame):
        # once tracking, velocities from frame-to-frame fits added their noise to the start and
        # were worse on the held-out dev split (mean keypoint error, 40 sequences a suite: motion
        # 16.4 -> 18.2, scenes 39.7 -> 45.5 mm; measured on dev only, not on the test split).
        if theta is None or last is None or status != "init" or last[2] != "init":
            return
        dt = (frame.t_ns - last[0]) * 1e-9
        if 0 < dt <= self.config.predict_gap_s:
            dR = exp_so3(theta[3:6]) @ exp_so3(last[1][3:6]).T
            self._velocity = ((theta[0:3] - last[1][0:3]) / dt, log_so3(dR) / dt)

    def _points_near_estimate(self, frame: Frame, theta: np.ndarray) -> tuple[np.ndarray, Silhouette | None,
                                                                               np.ndarray | None]:
        """Depth points in a box around the (predicted) estimate θ (its projection ± a margin),
        then culled by their distance to the model there; the forearm beyond the model's stub is
        dropped."""
        cfg = self.config
        pose = self.model.forward(theta)
        A, B = self.capsules.posed(pose)
        ref = np.concatenate([A, B])
        intr = frame.intrinsics
        z = ref[:, 2]
        if np.any(z <= 0.05):
            return np.zeros((0, 3)), None, None
        uv = intr.project(ref)
        zmin, zmax = z.min() - cfg.depth_margin, z.max() + cfg.depth_margin
        pad = intr.fx * cfg.roi_margin / max(zmin, 0.2)
        u0 = int(max(np.floor(uv[:, 0].min() - pad), 0))
        u1 = int(min(np.ceil(uv[:, 0].max() + pad) + 1, intr.width))
        v0 = int(max(np.floor(uv[:, 1].min() - pad), 0))
        v1 = int(min(np.ceil(uv[:, 1].max() + pad) + 1, intr.height))
        if u1 <= u0 or v1 <= v0:
            return np.zeros((0, 3)), None, None
        d = frame.depth[v0:v1, u0:u1]
        seg_cfg = self.segmenter.config
        mask, vs, us = window_candidates(frame, v0, v1, u0, u1, max(zmin, seg_cfg.z_min),
                                         min(zmax, self._far_limit(pose, A, B)), seg_cfg)
        if len(vs) < cfg.min_points:
            return np.zeros((0, 3)), None, None
        sil = Silhouette(mask, u0, v0)
        # thin out before the distance test (it costs per point)
        step = max(1, len(vs) // (3 * cfg.max_points))
        vs, us = vs[::step], us[::step]
        zz = d[vs, us].astype(np.float64)
        P = np.stack([(us + u0 - intr.cx) / intr.fx * zz, (vs + v0 - intr.cy) / intr.fy * zz, zz], axis=1)
        # the forearm beyond the model's stub (root-frame x below the stub's end) is not modelled
        q = (P - pose.t) @ pose.M
        stub = self.model.shape.forearm_length * self.model.shape.scale
        P = P[q[:, 0] > -stub]
        if len(P) < cfg.min_points:
            return P, sil, None
        check = self._subsample(P, cfg.check_points)
        dist = self.capsules.distances(pose, P)
        P = P[dist < cfg.cull_distance]
        return self._subsample(P, cfg.max_points), sil, check

    # ------------------------------------------------------------------ size calibration
    def _calibrate_scale(self, theta: np.ndarray, data: DataTerm) -> None:
        """One damped step on the model's log scale from the matches' residuals across the view
        ray. For closest-point matches the residual lies along the surface normal, so this is the
        normal residual weighted by how far the normal tilts away from the ray: the evidence comes
        from the hand's outline in the image, not from the surfaces facing the camera, where any
        depth offset between the model's surface and the hand's reads as a size. The step along
        the normals had run the scale away on held-out hands (to 1.25 on a hand of 1.04); this one
        stays near (1.04 there) but is still biased upwards, only less (0.91 -> 1.00), and moves
        slowly (synthetic hands of 0.90 and 1.12: 0.93 and 1.10 after 60 frames). Held-out dev
        split (tuned on), 16 sequences a suite, mean keypoint error: motion 24.5 -> 16.7, gestures
        26.6 -> 24.1, scenes 18.4 -> 13.9 mm; the test split (not tuned on), 16 a suite: 22.5 ->
        14.3, 24.9 -> 23.7, 59.5 -> 61.0 mm (the benchmark's 6 / 8 / 8: 16.6 -> 15.2, 18.4 -> 18.4,
        24.1 -> 30.8 mm, ``tracking.heldout`` in benchmarks/tracking.py); the synthetic benchmark
        3.49 -> 3.54 mm (4.38 with no calibration at all)."""
        corr = data.corr
        w = data.robust_weights(corr)
        view = corr.model_points / np.linalg.norm(corr.model_points, axis=1, keepdims=True)
        d = data.points - corr.model_points
        # Only clean evidence: front-facing matches (rim matches of points behind the model, e.g.
        # a sensor's flying pixels at depth edges, would always ask for a bigger hand) within 6 mm.
        front = np.einsum("ij,ij->i", corr.normals, view) < -0.2
        w = w * (front & (np.linalg.norm(d, axis=1) < 0.006))
        # The forearm stub is no measure of the hand's size (a thicker arm asked for a bigger hand)
        w = w * (corr.bones != FOREARM_BONE)
        if w.sum() <= 0:
            return
        # d(model point)/d(log scale) = c - t (the model scales about its root), and the residual,
        # both with their components along the view ray taken out
        Js = corr.model_points - theta[0:3]
        Js = Js - view * np.einsum("ij,ij->i", Js, view)[:, None]
        e = d - view * np.einsum("ij,ij->i", d, view)[:, None]
        den = float(np.sum(w[:, None] * Js * Js))
        if den <= 1e-12:
            return
        dlog = float(np.sum(w[:, None] * Js * e)) / den
        dlog = float(np.clip(0.8 * dlog, -0.03, 0.03))  # damped steps: noise averages out over frames
        new = float(np.clip(self.scale * np.exp(dlog), *self.config.scale_range))
        if abs(new / self.scale - 1.0) > 1e-4:
            self._set_model(new)

    # ------------------------------------------------------------------ initialisation
    def _initialise(self, frame: Frame, seg, ms: dict) -> HandState:
        res, data = self._timed_search(frame, seg, ms)
        return self._fresh(frame, seg, res, data, ms)

    def _timed_search(self, frame: Frame, seg, ms: dict):
        """``_search``'s winner and data term, its milliseconds in ``ms["init"]``."""
        t = time.perf_counter()
        res, data, _ = self._search(frame, seg)
        ms["init"] = (time.perf_counter() - t) * 1000
        return res, data

    def _replacement(self, frame: Frame, seg, ms: dict) -> tuple[HandState | None, tuple | None]:
        """The whole-frame check found the tracked estimate away from the segmented hand: the
        search on that hand, whose fit replaces the estimate (a fresh fit's state, as
        ``_initialise``) only when it is not behind the estimate (``_behind``) and explains the
        depth around itself as a tracked estimate must (``_explains_surroundings``): (that state,
        None). Refused: (None, (seg, the search's result, its data term)), the estimate stands
        (its tracked step applies the same window test to it) and nothing about it has changed.

        The segmentation can be the one that is wrong (a palm centre at the elbow of an arm
        hanging in front of the body, at the far end of an arm seen along its length): its fits
        lie on the arm or the body behind the hand. Held-out dev split, 40 sequences a suite: of
        the 10 estimates the check dropped (gestures 0-39, scenes 0-39 and 40-79; none in motion),
        8 lay within 20 mm of the truth and their fresh fits 160-560 mm off; 2 lay 295 and 419 mm
        off, on the body, and their fresh fits 21 and 11 mm. The same test refuses the search
        again's winner (``_beats``), which had switched good estimates to the arm. Both together
        against the check's fresh fit always taken, mean keypoint error (tracked frames over 25 mm):
        scenes 0-39 18.35 -> 12.30 mm (7.5 -> 5.3%, over 80 mm 2.0 -> 0.0%), scenes 40-79
        30.13 -> 29.66 (21.5 -> 19.1%), gestures 13.36 -> 13.15 (4.3 -> 4.6%), motion 12.74 ->
        12.64 (6.5 -> 6.7%). The test split (24 sequences a suite, not tuned on), with the far-end
        rule (``SegmentationConfig.end_max_behind``): motion 12.20 -> 11.65 mm, gestures 11.88 ->
        11.82, scenes 40.51 -> 40.60, within the compiler's process-order noise."""
        res, data = self._timed_search(frame, seg, ms)
        far_track = self._far_track
        self._far_track = bool(seg.far)  # the window the replacement's surroundings are looked for in
        behind = self._behind(res.theta, self.theta)
        if behind or not self._explains_surroundings(frame, res.theta):
            self._far_track = far_track
            log.debug("frame %d: the search's fit %s: the estimate stands", frame.index,
                      "lies behind it" if behind else "does not explain its surroundings")
            return None, (seg, res, data)
        self.tracking = False
        return self._fresh(frame, seg, res, data, ms), None

    def _explains_surroundings(self, frame: Frame, theta: np.ndarray) -> bool:
        """The tracked step's window tests of θ on ``frame`` (not its residual, which needs a
        fit on those points): of the depth points around it (its window, ``_points_near_estimate``)
        at most ``lost_outlier_fraction`` lie further than ``outlier_mm`` from the model, and no
        finger lies where the depth shows free space."""
        _, _, check = self._points_near_estimate(frame, theta)
        if check is None or len(check) < self.config.min_points:
            return False
        if self._unexplained(self.capsules.distances(self.model.forward(theta), check)) > self.config.lost_outlier_fraction:
            return False
        return not self._ghost_fingers(theta, frame)

    def _unexplained(self, distances: np.ndarray) -> float:
        """The share of points whose distance to the model (metres) exceeds ``outlier_mm``."""
        return float(np.mean(distances > self.config.outlier_mm / 1000))

    def _fresh(self, frame: Frame, seg, res, data, ms: dict) -> HandState:
        """The state of a fresh fit (the search's result ``res`` on ``data``), with the checks
        that hold it back from being tracked on."""
        # a hand that the farther look found is tracked and checked out there; one that the working
        # volume found is not (an estimate sliding back off it onto the arm or body behind gets no
        # data beyond the volume to hold on to)
        self._far_track = bool(seg.far)
        # a fit on the forearm's far end is not a velocity's or the size's evidence either
        off_end = self._off_the_arm_end(self.model.keypoints(res.theta), seg)
        piece = seg.piece
        state = self._finish(frame, res.theta, data, res.iterations, ms, "init", held_back=off_end or piece)
        if self.config.init_border_px > 0 and self.tracking and self._cut_by_border(state.keypoints_m, frame):
            # A hand cut by the image's edge (entering the view) is only part of the evidence: the
            # next frame initialises again rather than tracking on from a partial view's fit.
            self.tracking = False
            state.reason = HELD_AT_IMAGE_EDGE
        elif self.tracking and off_end:
            self.tracking = False
            state.reason = HELD_OFF_ARM_END
        elif self.tracking and piece:
            # a piece of an arm is the last choice of the segmentation, no hand's evidence
            self.tracking = False
            state.reason = HELD_ON_A_PIECE
        return state

    def _off_the_arm_end(self, keypoints: np.ndarray, seg) -> bool:
        """Whether a fit's palm (its keypoints, camera frame) lies more than ``init_axis_offset``
        from the segmentation's arm-axis palm centre (``Segmentation.axis_center``; where the
        segmentation gave no second opinion, its palm centre)."""
        limit = self.config.init_axis_offset
        if limit <= 0 or seg.axis_center is None:
            return False
        return bool(np.linalg.norm(palm_centre(keypoints) - seg.axis_center) > limit)

    def _cut_by_border(self, keypoints: np.ndarray, frame: Frame) -> bool:
        """Whether a fit's hand keypoints (not the wrist: a hand reaching in from the image's edge
        is whole with its forearm cut) reach beyond, or to within ``init_border_px`` pixels of,
        the image's edge."""
        intr, m = frame.intrinsics, self.config.init_border_px
        keypoints = keypoints[1:]
        if not np.isfinite(keypoints).all() or np.any(keypoints[:, 2] <= 0.05):
            return True
        uv = intr.project(keypoints)
        return bool(np.any(uv < m) or np.any(uv[:, 0] > intr.width - 1 - m) or np.any(uv[:, 1] > intr.height - 1 - m))

    def _search(self, frame: Frame, seg):
        """The initialisation's search on a segmented hand: (the winner's solver result, the data
        term on the initialisation's points, the terms it was refined on)."""
        return _drive(self._search_steps(frame, seg))

    def _search_data(self, seg) -> tuple[np.ndarray, Silhouette]:
        """The initialisation's points (camera frame, metres) and silhouette of a segmented hand."""
        pts = self._subsample(seg.points, self.config.init_points)
        ys, xs = np.nonzero(seg.mask)
        pad = 20
        v0, u0 = max(ys.min() - pad, 0), max(xs.min() - pad, 0)
        return pts, Silhouette(seg.mask[v0:ys.max() + pad, u0:xs.max() + pad], u0, v0)

    def _init_terms(self, pts: np.ndarray, sil: Silhouette, intr) -> tuple[DataTerm, list]:
        """The initialisation's data term on ``pts`` (the longer forearm) and its terms."""
        data = DataTerm(pts, self._init_capsules, point_weight=self.config.init_point_to_point)
        return data, self._terms(data, sil, intr, None)

    def _search_steps(self, frame: Frame, seg):
        """``_search`` in two pieces: a generator that yields after the hypotheses' ranking (10-15
        ms on this project's 2-core machine) and returns what ``_search`` returns after the race
        (15-20 ms), so that the search again can run over the idle time of several frames
        (``idle()``)."""
        cfg = self.config
        pts, sil = self._search_data(seg)
        # A race: every hypothesis aligned rigidly on a sparse sample of the points (cheap); then
        # rounds of a few iterations each, on fewer candidates per round (``init_race``): the first
        # in PC space (the 6 + l system: posture moves with the orientation), the others in the
        # final stage, the last on all the points. Energies after a few iterations only tell the
        # basins apart roughly (a flipped palm can lead a right one that still has its posture to
        # find), so each round keeps several. In the last round a candidate that puts a finger where
        # the depth shows free space (fingers one slot off) loses to any that does not.
        sparse = DataTerm(self._subsample(pts, cfg.init_screen_points), self._init_capsules,
                          point_weight=cfg.init_point_to_point)
        sparse_terms = self._terms(sparse, sil, frame.intrinsics, None)
        ranked = self._rigid_ranked(self._hypotheses(pts, seg.palm_center, seg.arm_direction), sparse, sparse_terms)
        if self.proposals is not None:
            proposed = self.proposals.propose(seg.points, seg.palm_center, cfg.init_proposals, cfg.side)
            looked_up = self._rigid_ranked([self.model.clamp(th) for th in proposed], sparse, sparse_terms)
            keep0 = cfg.init_race[0][0]
            sure = looked_up[:cfg.init_proposal_slots]
            rest = sorted(ranked + looked_up[cfg.init_proposal_slots:], key=lambda x: x[0])
            ranked = rest[:max(keep0 - len(sure), 0)] + sure + rest[max(keep0 - len(sure), 0):]
        yield
        data, terms = self._init_terms(pts, sil, frame.intrinsics)
        thetas = [th for _, th in ranked]
        iterations = 0
        for r, (keep, iters) in enumerate(cfg.init_race):
            last = r == len(cfg.init_race) - 1
            scored = []
            for th in thetas[:keep]:
                res = (self._screen(th, sparse_terms, iters) if r == 0 else
                       self._continue(th, terms if last else sparse_terms, iters))
                iterations += res.iterations
                ghosts = bool(self._ghost_fingers(res.theta, frame)) if last else False
                scored.append(((ghosts, res.energy), res.theta))
            scored.sort(key=lambda x: x[0])
            thetas = [th for _, th in scored]
        res = self._continue(thetas[0], terms, cfg.init_iterations)
        return res._replace(iterations=iterations + res.iterations), data, terms

    def _ghost_fingers(self, theta: np.ndarray, frame: Frame) -> list[str]:
        if self.config.free_space is None:
            return []
        return fingers_in_free_space(self.model.keypoints(theta), frame.depth, frame.intrinsics, self.config.free_space)

    def _hypotheses(self, pts: np.ndarray, palm_center: np.ndarray,
                    arm_direction: np.ndarray | None = None) -> list[np.ndarray]:
        """Initial θ: the points' long (first principal) axis as the fingers' direction, either way
        along it, and ``init_rolls`` rolls of the palm about it (the palm towards the camera, away
        from it, seen from either side and between: the third principal axis alone cannot tell a
        palm from a back, nor is it defined for a hand seen edge-on), each with a few postures
        (relaxed, open, a fist, and the last estimate's). When the segmentation saw the forearm,
        the fingers point away from it: one direction only, and each posture is placed a second
        time with its farthest keypoint at the points' end along that axis (``init_end_shift``)."""
        mu = pts.mean(axis=0)
        _, sv, Vt = np.linalg.svd(pts - mu, full_matrices=False)
        e1 = Vt[0]
        postures = [self.rest_posture] + [self.model.clamp(np.concatenate([np.zeros(N_POSE), GESTURES[g]]))[N_POSE:]
                                          for g in self.config.init_gestures]
        if self.theta is not None:
            postures.append(self.theta[N_POSE:].copy())
        half_thickness = self.model.shape.palm_half_thickness * self.model.shape.scale
        # the palm centre seen by the camera is on the palm's surface: the model's lies half a
        # palm thickness behind it along the ray
        c = palm_center + half_thickness * palm_center / np.linalg.norm(palm_center)
        view = mu / np.linalg.norm(mu)
        axes = [e1, -e1]
        if arm_direction is not None and abs(e1 @ arm_direction) > 0.3:
            axes = [float(np.sign(e1 @ arm_direction)) * e1]
        if sv[0] < self.config.init_compact * sv[1]:
            # a compact blob: the fingers may point at the camera or away from it, where the long
            # axis says nothing (a hand seen end-on)
            tilt = np.cross(view, e1)
            axes += [np.cos(a) * -view + np.sin(a) * tilt for a in (0.4, -0.4)]
        rolls = 2 * np.pi * np.arange(self.config.init_rolls) / self.config.init_rolls
        cos, sin = np.cos(rolls)[:, None], np.sin(rolls)[:, None]
        # every axis's rolls as root rotations (columns x, y, z), and their rotation vectors
        Rs = []
        for x in axes:
            x = x / np.linalg.norm(x)
            # the root frame's z (dorsal) towards the camera at roll 0 (for an axis along the
            # view ray: any direction across it)
            z0 = x * (view @ x) - view
            if np.linalg.norm(z0) < 0.2:
                z0 = perpendicular(x)  # an axis along the view ray: any direction across it
            z0 /= np.linalg.norm(z0)
            y0 = np.cross(z0, x)
            z = cos * z0 + sin * y0
            Rs.append(np.stack([np.broadcast_to(x, z.shape), np.cross(z, x), z], axis=2))
        Rs = np.concatenate(Rs)
        rotvecs = [log_so3(R) for R in Rs]
        # with the forearm seen, the segmented palm centre often lies back on the arm: each posture
        # is also placed with its farthest keypoint at the data's end along the fingers' axis
        to_end = arm_direction is not None and len(axes) == 1 and self.config.init_end_shift > 0
        if to_end:
            xa = axes[0] / np.linalg.norm(axes[0])
            reach = float(np.max(pts @ xa) - c @ xa)
        out = []
        for posture in postures:
            th0 = np.concatenate([np.zeros(N_POSE), posture])
            kp = self.model.keypoints(th0)
            # at the identity root the keypoints are S p: a rotated hand's palm is R (S p_palm) + t, at c
            pk = palm_centre(kp)
            ts = c - Rs @ pk
            if to_end:
                ext = float(np.max((kp - pk) @ Rs[0].T @ xa))  # the same for every roll about xa
                shift = reach - ext
                if abs(shift) > self.config.init_end_shift:
                    ts = np.concatenate([ts, ts + shift * xa])
            for r, t in zip(rotvecs * (len(ts) // len(rotvecs)), ts):
                th = th0.copy()
                th[3:6] = r
                th[0:3] = t
                out.append(th)
        return out

    def _rigid_ranked(self, thetas: list[np.ndarray], data: DataTerm, terms: list) -> list[tuple[float, np.ndarray]]:
        """Each hypothesis aligned to the data term's points rigidly (closest points, Huber
        weights, Horn's fit, ``icp_iterations`` times, all in one compiled pass), with its energy on
        ``terms`` (the data term's from the alignment's last match), lowest first."""
        aligned = rigid_icp_batch(data.capsules, thetas, data.points, self.config.icp_iterations, data.huber)
        assert terms[0] is data
        others = terms[1:]
        # a term that depends on the posture alone (``posture_only``) is the same for every
        # rigidly aligned hypothesis of a posture: computed once per posture; one that offers
        # ``rigid_energies`` (the silhouette) takes all of a posture's hypotheses in one pass,
        # as rigid motions of the posture at the identity root (camera-frame points R S p + t)
        groups: dict = {}
        for h, th in enumerate(aligned.thetas):
            groups.setdefault(th[N_POSE:].tobytes(), []).append(h)
        per_term = np.zeros((len(others), len(aligned.thetas)))
        for members in groups.values():
            th0 = aligned.thetas[members[0]]
            canonical = np.concatenate([np.zeros(N_POSE), th0[N_POSE:]])
            pose0 = self.model.forward(canonical)
            for k, t in enumerate(others):
                if getattr(t, "posture_only", False):
                    per_term[k, members] = t.energy(self.model, pose0, canonical)
                elif hasattr(t, "rigid_energies"):
                    Rs = np.array([exp_so3(aligned.thetas[h][3:6]) for h in members])
                    ts = np.array([aligned.thetas[h][0:3] for h in members])
                    per_term[k, members] = t.rigid_energies(self.model, pose0, Rs, ts)
                else:
                    for h in members:
                        th = aligned.thetas[h]
                        per_term[k, h] = t.energy(self.model, self.model.forward(th), th)
        ranked = []
        for h, (th, loss) in enumerate(zip(aligned.thetas, aligned.loss)):
            energy = 0.0 + data.weight * float(loss)  # summed in the solver's order: the data term first
            for k in range(len(others)):
                energy += float(per_term[k, h])
            ranked.append((energy, th))
        ranked.sort(key=lambda x: x[0])
        return ranked
