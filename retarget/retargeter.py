"""Human hand state → robot joint positions.

Fingertip targets: the human fingertips relative to the wrist, in the human palm's axes (x distal,
y radial, z dorsal), scaled by the robot/human size ratio, turned into the robot palm's axes and
shifted so that the open human hand's fingertip centroid lands on the open robot hand's.

Two ways to q, both within the URDF's limits:
- ``ik``: damped least squares on the fingertip positions (Pinocchio frame Jacobians), warm-started;
- ``synergy`` (the fast path): the robot's own synergy basis (PCA of the robot postures that IK gives
  for the human posture corpus) and a linear map from the human PC coefficients α (the tracker's
  output) to the robot's α_r: q = clip(μ_r + W_r (A α + a₀)), optionally refined by a few IK
  iterations. The fitted map is cached per hand (invalidated when the URDF or config changes).

``Retargeter`` is the stateful per-stream wrapper: warm start, a first-order low-pass filter (lag
stated in ms), a joint-velocity limit, and on bad input (NaN, no hand) it holds the last command and
says so.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from tracker.errors import InputError
from tracker.model.hand_model import N_PARAMS, N_POSE, HandModel
from tracker.paths import cache_dir
from tracker.fit.synergies import SynergyBasis, default_basis_path

from .calibration import HUMAN_TIP, calibrate
from .kinematics import Capsules, solve
from .robot_hand import RobotHand, RobotHandConfig

log = logging.getLogger(__name__)

MAP_VERSION = 5  # 2: open posture, axes and scale from the calibration; 4: no pinch rows in the corpus IK;
# 5: the compiled solve (joints at a limit held out of the step)


def human_tip_vectors(model: HandModel, theta: np.ndarray, fingers: list[str]) -> np.ndarray:
    """(F, 3) human fingertips minus the wrist, in the human palm's axes (metres)."""
    pose = model.forward(theta)
    kp = model.keypoints(pose)
    palm = pose.frames[1]
    return (kp[[HUMAN_TIP[f] for f in fingers]] - kp[0]) @ palm[:3, :3]


class TargetMap:
    """Human fingertip vectors → robot fingertip targets in the robot palm frame.

    The robot's open posture, axes, handedness and (with ``scale: auto``) scale come from the URDF's
    geometry (``retarget.calibration``); ``R`` maps the human palm's (distal, radial, dorsal) axes
    onto the robot palm frame, a reflection for a left robot hand."""

    def __init__(self, robot: RobotHand, human: HandModel) -> None:
        self.robot = robot
        cfg = robot.config
        self.calibration = cal = calibrate(robot, human)
        if cfg.hand_axes is None:
            distal, radial, dorsal = cal.distal, cal.radial, cal.dorsal
        else:
            distal = np.asarray(cfg.hand_axes["distal"], dtype=float)
            radial = np.asarray(cfg.hand_axes["radial"], dtype=float)
            dorsal = np.asarray(cfg.hand_axes["dorsal"], dtype=float) if "dorsal" in cfg.hand_axes else cal.dorsal
        distal = distal / np.linalg.norm(distal)
        radial = radial - distal * (radial @ distal)
        radial /= np.linalg.norm(radial)
        right = np.cross(distal, radial)
        self.handedness = 1 if float(dorsal @ right) >= 0 else -1
        self.R = np.stack([distal, radial, self.handedness * right], axis=1)  # human axes → robot palm
        self.open_q = cal.open_q
        tips = cal.open_tips
        h_open = human_tip_vectors(human, np.zeros(28), robot.human_fingers)
        self.scale = cal.scale if cfg.scale is None else cfg.scale
        self.offset = tips.mean(axis=0) - self.scale * (h_open @ self.R.T).mean(axis=0)

    def targets(self, human_vectors: np.ndarray) -> np.ndarray:
        return self.scale * human_vectors @ self.R.T + self.offset


PINCH_CLOSE = 0.020  # m, human thumb tip to fingertip: at or below this the robot's tips are made to meet
PINCH_OPEN = 0.040  # m: above this the pinch term is off (between: the gap and the weight ramp)
PINCH_WEIGHT = 12.0  # the pinch residual's weight at full closure, against 1 for a fingertip target
PINCH_ITERATIONS = 8  # fingertip iterations at least, while a pinch is on
COLLISION_MARGIN = 0.003  # m between capsules of different fingers (1 and 2 mm left 1-2 Allegro frames colliding)
COLLISION_WEIGHT = 30.0
CONTACT_LIMIT_MM = 0.5  # a pinching pair's fingertip geometry (coal) penetrating deeper is solved again, apart
CONTACT_RETRIES = 3  # such re-solves a frame at most (2 left 2 Shadow frames at 1.0-1.1 mm)
COLLISION_ITERATIONS = 8  # extra iterations when the solve ends with fingers closer than the margin (4: Allegro
# pinched 10.4 mm in a frame the index and middle fingers were pushed apart in, 8: 7.8 mm)


_NO_CAPSULES = Capsules(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                        np.zeros((0, 2), dtype=np.int64), np.zeros(0))


class Pinch(NamedTuple):
    """Pinch rows of the fingertip IK: w (tips[a] − tips[b]) → w gap (pairs thumb, finger)."""

    a: np.ndarray  # (P,) fingertip indices (the thumb)
    b: np.ndarray  # (P,) the other finger
    w: np.ndarray  # (P,) weights
    gap: np.ndarray  # (P, 3) the wanted tips[a] − tips[b], palm frame
    closure: np.ndarray | None = None  # (P,) 0 (human pair at PINCH_OPEN) .. 1 (within PINCH_CLOSE: the tips touch)
    relief: np.ndarray | None = None  # (P,) m: this frame's fingertip capsules kept this much less overlapping


def pinch_terms(human_vectors: np.ndarray, targets: np.ndarray, human_fingers: list[str],
                contact: np.ndarray | None = None, apart: np.ndarray | None = None) -> Pinch | None:
    """DexPilot-style pinch rows from the human fingertips (wrist-relative, metres): when the human
    thumb tip is within PINCH_OPEN of another fingertip, the robot pair is pulled towards the scaled
    human gap shrunk, at PINCH_CLOSE, to surface contact, with a weight rising as the human pair
    closes. ``contact`` (F, F): the tip-frame distance at which two robot fingertips' surfaces touch
    (``CapsuleSet.contact``, ``retarget.pinch.calibrate_contact``; aimed at 0 mm, the tip frames of
    Allegro's and Shadow's fingertips drove their geometry 5-7 mm into each other); None: 0.
    ``apart`` (F, F): how much further apart the tip frames are when the fingertips' capsules are the
    collision margin apart (``CapsuleSet.touch`` + margin): between PINCH_CLOSE and PINCH_OPEN the
    aim stays at least that fraction of it from contact that the collision rows keep the capsules
    apart (``CapsuleSet.rest_for``), so that the two never pull against each other."""
    if "thumb" not in human_fingers:
        return None
    t = human_fingers.index("thumb")
    d = np.linalg.norm(human_vectors - human_vectors[t], axis=1)
    d[t] = np.inf
    on = np.nonzero(d < PINCH_OPEN)[0]
    if not len(on):
        return None
    s = np.clip((d[on] - PINCH_CLOSE) / (PINCH_OPEN - PINCH_CLOSE), 0.0, 1.0)
    g = targets[t] - targets[on]
    n = np.linalg.norm(g, axis=1)
    c = np.zeros(len(on)) if contact is None else contact[t, on]
    mag = c + s * np.maximum(n - c, 0.0)
    if apart is not None:
        mag = np.maximum(mag, c + s * apart[t, on])
    gap = g * (mag / np.maximum(n, 1e-9))[:, None]
    return Pinch(np.full(len(on), t), on, PINCH_WEIGHT * (1.0 - s) + 1e-3, gap, 1.0 - s)


def pinch_targets(targets: np.ndarray, pinch: Pinch) -> np.ndarray:
    """The fingertip targets of a pinching pair drawn towards their meeting points (either side of
    the midpoint, ``pinch.gap`` apart, as closed as the pinch is), so that the position rows agree
    with the pinch rows."""
    out = targets.copy()
    c = (pinch.w - 1e-3) / PINCH_WEIGHT  # 0 open .. 1 closed
    mid = 0.5 * (targets[pinch.a] + targets[pinch.b])
    out[pinch.b] += c[:, None] * (mid - 0.5 * pinch.gap - targets[pinch.b])
    out[pinch.a[0]] += np.mean(c[:, None] * (mid + 0.5 * pinch.gap - targets[pinch.a]), axis=0)
    return out


_NO_PINCH = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 3)))


def ik_solve(robot: RobotHand, targets: np.ndarray, q0: np.ndarray, iterations: int = 10,
             damping: float = 1e-4, max_step: float = 0.35, tol: float = 1e-6, pinch: Pinch | None = None,
             collision=None, margin: float | None = None) -> np.ndarray:
    """Fingertip positions onto ``targets`` (F, 3) by damped least squares within the limits
    (Levenberg-Marquardt: a step that does not lower the error is retried with more damping; no
    joint moves more than ``max_step`` rad per iteration, which keeps straight, singular fingers sane).
    Compiled: ``retarget.kinematics.solve``.

    ``pinch``: extra rows pulling thumb/finger pairs together (``pinch_terms``). ``collision``: a
    ``retarget.collision.CapsuleSet``: pairs of capsules on different fingers closer than ``margin``
    are pushed apart (rows in every iteration and trial step, up to COLLISION_ITERATIONS more
    iterations while a pair is that close at the end); the fingertip links of a pair the human is
    pinching (within PINCH_CLOSE) may touch (``CapsuleSet.rest_for``), never pass through."""
    k = robot.kin
    margin = COLLISION_MARGIN if margin is None else margin
    pa, pb, pw, pgap = _NO_PINCH if pinch is None else (pinch.a.astype(np.int64), pinch.b.astype(np.int64),
                                                          np.asarray(pinch.w, float), np.asarray(pinch.gap, float))
    if collision is None:
        caps, rest, use = _NO_CAPSULES, _NO_CAPSULES.rest, False
    else:
        caps, rest, use = collision.arrays, collision.rest_for(pinch, margin), True
    skip = np.zeros(len(caps.pairs), dtype=np.bool_)
    return solve(np.asarray(q0, dtype=float), robot.lower, robot.upper, int(iterations), float(damping),
                 float(max_step), float(tol), COLLISION_ITERATIONS if use else 0,
                 k.parent, k.place, k.axis, k.kind, k.anc, k.tip_joint, k.tip_place, k.tip_moves, k.palm_joint,
                 k.palm_place, k.E, k.c, np.ascontiguousarray(targets, dtype=float), pa, pb, pw, pgap, use,
                 caps.joint, caps.a, caps.b, caps.radius, caps.pairs, rest, skip, float(margin), COLLISION_WEIGHT)


class SynergyMap(NamedTuple):
    """The robot's synergy basis (mean, W_r) and the map α_r = A α + a0 from human PC coefficients."""

    mean: np.ndarray  # (n,)
    W: np.ndarray  # (n, l_r)
    eigenvalues: np.ndarray  # (n,)
    A: np.ndarray  # (l_r, l)
    a0: np.ndarray  # (l_r,)
    fingertip_error_mm: float  # over the corpus: linear map vs the IK targets
    explained_variance: np.ndarray  # cumulative, robot PCA
    finger_error_mm: np.ndarray  # (F,) the same, per finger


def fit_synergy_map(robot: RobotHand, human: HandModel, basis: SynergyBasis, targets: TargetMap,
                    postures: np.ndarray, robot_pcs: int | None = None, iterations: int = 25) -> SynergyMap:
    """Corpus postures → human α and robot q (IK onto the mapped fingertips, warm-started along the
    corpus) → robot PCA → least-squares α → α_r. No pinch rows here: fitted to pinch-pulled postures
    the linear map followed the open hand worse (Allegro: +2 mm fingertip error on open frames);
    the refinement's pinch term closes pinches (``Retargeter._refine``)."""
    n = len(postures)
    Q = np.empty((n, robot.n))
    q = targets.open_q.copy()
    theta = np.zeros(28)
    T = np.empty((n, len(robot.finger_names), 3))
    for i, post in enumerate(postures):
        theta[N_POSE:] = post
        h = human_tip_vectors(human, theta, robot.human_fingers)
        T[i] = targets.targets(h)
        q = ik_solve(robot, T[i], q, iterations=iterations)
        Q[i] = q
    mu = Q.mean(axis=0)
    vals, vecs = np.linalg.eigh(np.cov(Q - mu, rowvar=False))
    order = np.argsort(vals)[::-1]
    vals, vecs = np.maximum(vals[order], 0), vecs[:, order]
    l_r = robot_pcs or min(robot.n, basis.pcs + 2)
    W = vecs[:, :l_r]
    alpha_h = (postures - basis.mean) @ basis.W  # (n, l)
    alpha_r = (Q - mu) @ W  # (n, l_r)
    X = np.hstack([alpha_h, np.ones((n, 1))])
    coef, *_ = np.linalg.lstsq(X, alpha_r, rcond=None)
    A, a0 = coef[:-1].T, coef[-1]
    q_lin = robot.clamp(mu + (alpha_h @ A.T + a0) @ W.T)
    per = np.array([np.linalg.norm(robot.fingertips(ql) - t, axis=1) for ql, t in zip(q_lin[::5], T[::5])]) * 1000
    cum = np.cumsum(vals) / max(vals.sum(), 1e-12)
    return SynergyMap(mu, W, vals, A, a0, float(per.mean()), cum, per.mean(axis=0))


def load_or_fit_map(robot: RobotHand, human: HandModel, basis: SynergyBasis, targets: TargetMap,
                    postures_fn, cache: bool = True) -> SynergyMap:
    key = f"{robot.config.digest()}-{basis.provenance.get('digest', 'x')}-{basis.pcs}-v{MAP_VERSION}"
    path = cache_dir() / f"retarget-{robot.name}-{key}.npz"
    if cache and path.is_file():
        try:
            with np.load(path) as z:
                return SynergyMap(z["mean"], z["W"], z["eigenvalues"], z["A"], z["a0"], float(z["err"]), z["cum"],
                                  z["finger_err"])
        except (OSError, ValueError, KeyError):
            log.warning("ignoring unreadable retargeting cache %s", path)
    t = time.perf_counter()
    sm = fit_synergy_map(robot, human, basis, targets, postures_fn())
    log.info("fitted the synergy map of %s in %.1f s (fingertip error %.1f mm)", robot.name, time.perf_counter() - t,
             sm.fingertip_error_mm)
    if cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, mean=sm.mean, W=sm.W, eigenvalues=sm.eigenvalues, A=sm.A, a0=sm.a0,
                     err=sm.fingertip_error_mm, cum=sm.explained_variance, finger_err=sm.finger_error_mm)
        except OSError:
            pass
    return sm


@dataclass
class RetargetResult:
    q: np.ndarray  # actuated joint positions (rad)
    alpha_r: np.ndarray | None  # the robot synergy coefficients
    status: str  # "ok" | "held" (bad input: the last command is held)
    reason: str = ""
    us: float = 0.0


class Retargeter:
    """Stateful per-stream retargeter: human θ (and α) → robot q, filtered and rate limited.

    ``method``: "synergy" (linear map, optionally + ``refine`` IK iterations; default: the hand
    config's ``refine_iterations``; 0: the linear map alone, no pinch or collision terms) or "ik".
    ``pinch``: the robot's tips meet when the human's do (``pinch_terms``); ``collision``: fingers
    kept apart (capsules fitted to the URDF's collision geometry, ``retarget.collision``; default:
    the hand config's ``self_collision``).
    ``cutoff_hz``: first-order low-pass on q (lag ≈ 1 / (2π f_c)); ``max_velocity`` rad/s.
    """

    def __init__(self, config: str | Path | RobotHandConfig, method: str = "synergy", refine: int | None = None,
                 cutoff_hz: float = 8.0, max_velocity: float = 6.0, basis: SynergyBasis | None = None,
                 human: HandModel | None = None, cache: bool = True, pinch: bool = True,
                 collision: bool | None = None) -> None:
        if method not in ("synergy", "ik"):
            raise InputError(f"retarget method must be synergy or ik, got {method!r}")
        cfg = config if isinstance(config, RobotHandConfig) else RobotHandConfig.load(config)
        self.robot = RobotHand(cfg)
        self.human = human or HandModel()
        self.basis = basis or SynergyBasis.load(default_basis_path())
        self.targets = TargetMap(self.robot, self.human)
        self.method = method
        self.refine = cfg.refine_iterations if refine is None else refine
        self.cutoff_hz = cutoff_hz
        self.max_velocity = max_velocity
        self.pinch = pinch
        self.collision = None
        if cfg.self_collision if collision is None else collision:
            from .collision import CapsuleSet

            self.collision = CapsuleSet.build(self.robot, self.targets.open_q)
        self._set_apart()
        self.checker = None  # the exact fingertip geometry (coal): a pinch's fingertips touch, not overlap
        if self.collision is not None and pinch:
            from .collision import CollisionChecker

            try:
                self.checker = CollisionChecker(self.robot)
            except Exception as e:  # noqa: BLE001 - no coal or no collision geometry: the capsules alone
                log.info("%s: pinch contact checked on the capsules alone (%s)", cfg.urdf, e)
        self.contact = None  # (F, F) tip-frame distance of touching fingertips: a pinch aims at surface contact
        self.map = None
        if method == "synergy":
            from tracker.model.posture_corpus import grasp_corpus

            self.map = load_or_fit_map(self.robot, self.human, self.basis, self.targets, grasp_corpus, cache)
        if pinch:
            from .pinch import load_or_calibrate_contact

            self.contact = load_or_calibrate_contact(self, cache)
        # The first solve compiles the IK kernels (numba, cached on disk: 12 s on a fresh install
        # here). Done now, so that the first command of a session does not stall for it (the
        # robot's watchdog would see a silent sender).
        self._set_apart()  # the contact calibration may have moved the touching distances
        self.solve(self.human.clamp(np.zeros(N_PARAMS)), q0=self.robot.safe.copy())
        self.reset()

    def _set_apart(self) -> None:
        """How far apart two fingertips' frames keep when they may not touch: fixed once the
        touching distances are known, so not worked out again every frame."""
        self._apart = None if self.collision is None else self.collision.touch + COLLISION_MARGIN

    @property
    def lag_ms(self) -> float:
        """The low-pass filter's lag (its time constant) in milliseconds."""
        return 1000.0 / (2 * np.pi * self.cutoff_hz) if self.cutoff_hz > 0 else 0.0

    def reset(self) -> None:
        self.q = self.robot.safe.copy()
        self.q_raw = self.q.copy()
        self.t_last: float | None = None

    def solve(self, theta: np.ndarray, alpha: np.ndarray | None = None, q0: np.ndarray | None = None) -> tuple:
        """Unfiltered q for one human posture; returns (q, α_r)."""
        q0 = self.q_raw if q0 is None else q0
        if self.method == "ik":
            return self._refine(theta, q0, 10), None
        a = self.basis.to_alpha(theta)[N_POSE:] if alpha is None else np.asarray(alpha)[N_POSE:]
        ar = self.map.A @ a + self.map.a0
        q = self.robot.clamp(self.map.mean + self.map.W @ ar)
        if self.refine > 0:
            q = self._refine(theta, q, self.refine)
        return q, ar

    def _refine(self, theta: np.ndarray, q: np.ndarray, iterations: int) -> np.ndarray:
        h = human_tip_vectors(self.human, theta, self.robot.human_fingers)
        t = self.targets.targets(h)
        pinch = pinch_terms(h, t, self.robot.human_fingers, self.contact, self._apart) if self.pinch else None
        if pinch is None:
            return ik_solve(self.robot, t, q, iterations=iterations, collision=self.collision)
        iterations = max(iterations, PINCH_ITERATIONS)
        q = ik_solve(self.robot, pinch_targets(t, pinch), q, iterations=iterations, pinch=pinch,
                     collision=self.collision)
        if self.checker is None:
            return q
        # the capsules' overlap that leaves the fingertips touching was found in one pinch
        # (``calibrate_contact``); approached otherwise, the geometry may overlap: solved again apart
        pairs = list(zip(pinch.a, pinch.b))
        relief = np.zeros(len(pairs))
        for _ in range(CONTACT_RETRIES):
            over = -self.checker.tip_gaps_mm(q, pairs) - CONTACT_LIMIT_MM
            if not (over > 0).any():
                break
            relief += np.where(over > 0, over + CONTACT_LIMIT_MM, 0.0) / 1000.0
            n = np.linalg.norm(pinch.gap, axis=1)
            p2 = pinch._replace(gap=pinch.gap * ((n + relief) / np.maximum(n, 1e-9))[:, None], relief=relief)
            q = ik_solve(self.robot, pinch_targets(t, p2), q, iterations=iterations, pinch=p2,
                         collision=self.collision)
        return q

    def step(self, theta, alpha=None, t: float | None = None) -> RetargetResult:
        """One frame: ``theta`` (28) from the tracker (None or NaN: hold the last command)."""
        t0 = time.perf_counter()
        now = time.monotonic() if t is None else t
        if theta is None or not np.all(np.isfinite(theta)) or (alpha is not None and not np.all(np.isfinite(alpha))):
            if self.t_last is not None:
                self.t_last = now  # the robot holds q from now on: later steps are rate-limited from here
            return RetargetResult(self.q.copy(), None, "held", "human state missing or not finite",
                                  (time.perf_counter() - t0) * 1e6)
        q, ar = self.solve(np.asarray(theta, dtype=float), alpha)
        self.q_raw = q
        dt = 1 / 30.0 if self.t_last is None else max(now - self.t_last, 1e-4)
        if self.t_last is None:
            out = q
        else:
            k = 1.0 - np.exp(-2 * np.pi * self.cutoff_hz * dt) if self.cutoff_hz > 0 else 1.0
            out = self.q + k * (q - self.q)
            step = np.clip(out - self.q, -self.max_velocity * dt, self.max_velocity * dt)
            out = self.q + step
        self.q = self.robot.clamp(out)
        self.t_last = now
        return RetargetResult(self.q.copy(), ar, "ok", "", (time.perf_counter() - t0) * 1e6)
