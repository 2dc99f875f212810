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
from tracker.model.hand_model import FINGERS, N_POSE, HandModel
from tracker.paths import cache_dir
from tracker.fit.synergies import SynergyBasis, default_basis_path

from .robot_hand import RobotHand, RobotHandConfig

log = logging.getLogger(__name__)

HUMAN_TIP = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "pinky": 20}
MAP_VERSION = 1


def human_tip_vectors(model: HandModel, theta: np.ndarray, fingers: list[str]) -> np.ndarray:
    """(F, 3) human fingertips minus the wrist, in the human palm's axes (metres)."""
    pose = model.forward(theta)
    kp = model.keypoints(pose)
    palm = pose.frames[1]
    return (kp[[HUMAN_TIP[f] for f in fingers]] - kp[0]) @ palm[:3, :3]


class TargetMap:
    """Human fingertip vectors → robot fingertip targets in the robot palm frame."""

    def __init__(self, robot: RobotHand, human: HandModel) -> None:
        self.robot = robot
        cfg = robot.config
        open_q = robot.clamp(np.zeros(robot.n))
        tips = robot.fingertips(open_q)
        non_thumb = [i for i, h in enumerate(robot.human_fingers) if h != "thumb"]
        if cfg.hand_axes is None:
            distal = tips[non_thumb].mean(axis=0)
            distal /= np.linalg.norm(distal)
            radial_fingers = sorted(non_thumb, key=lambda i: FINGERS.index(robot.human_fingers[i]))
            radial = tips[radial_fingers[0]] - tips[radial_fingers[-1]]
        else:
            distal = np.asarray(cfg.hand_axes["distal"], dtype=float)
            radial = np.asarray(cfg.hand_axes["radial"], dtype=float)
        distal = distal / np.linalg.norm(distal)
        radial = radial - distal * (radial @ distal)
        radial /= np.linalg.norm(radial)
        self.R = np.stack([distal, radial, np.cross(distal, radial)], axis=1)  # human axes → robot palm
        h_open = human_tip_vectors(human, np.zeros(28), robot.human_fingers)
        if cfg.scale is None:
            self.scale = float(np.mean(np.linalg.norm(tips[non_thumb], axis=1)) /
                               np.mean(np.linalg.norm(h_open[non_thumb], axis=1)))
        else:
            self.scale = cfg.scale
        self.offset = tips.mean(axis=0) - self.scale * (h_open @ self.R.T).mean(axis=0)

    def targets(self, human_vectors: np.ndarray) -> np.ndarray:
        return self.scale * human_vectors @ self.R.T + self.offset


def ik_solve(robot: RobotHand, targets: np.ndarray, q0: np.ndarray, iterations: int = 10,
             damping: float = 1e-4, max_step: float = 0.35, tol: float = 1e-6) -> np.ndarray:
    """Fingertip positions onto ``targets`` (F, 3) by damped least squares within the limits
    (Levenberg-Marquardt: a step that does not lower the error is retried with more damping; no
    joint moves more than ``max_step`` rad per iteration, which keeps straight, singular fingers sane)."""
    q = robot.clamp(np.asarray(q0, dtype=float))
    lam = damping
    eye = np.eye(robot.n)
    tips, J = robot.fingertip_jacobians(q)
    err = float(np.sum((targets - tips) ** 2))
    for it in range(iterations):
        e = (targets - tips).reshape(-1)
        Jf = J.reshape(-1, robot.n)
        A = Jf.T @ Jf
        g = Jf.T @ e
        for _ in range(6):
            dq = np.linalg.solve(A + lam * eye, g)
            m = np.abs(dq).max()
            if m > max_step:
                dq *= max_step / m
            q_new = robot.clamp(q + dq)
            tips_new = robot.fingertips(q_new)  # positions only: cheaper than a Jacobian for a trial
            err_new = float(np.sum((targets - tips_new) ** 2))
            if err_new < err:
                lam = max(lam * 0.3, 1e-7)
                break
            lam *= 10.0
        else:
            break
        converged = err - err_new < tol * tol
        q, err = q_new, err_new
        if converged or it == iterations - 1:
            break
        tips, J = robot.fingertip_jacobians(q)
    return q


class SynergyMap(NamedTuple):
    """The robot's synergy basis (mean, W_r) and the map α_r = A α + a0 from human PC coefficients."""

    mean: np.ndarray  # (n,)
    W: np.ndarray  # (n, l_r)
    eigenvalues: np.ndarray  # (n,)
    A: np.ndarray  # (l_r, l)
    a0: np.ndarray  # (l_r,)
    fingertip_error_mm: float  # over the corpus: linear map vs the IK targets
    explained_variance: np.ndarray  # cumulative, robot PCA


def fit_synergy_map(robot: RobotHand, human: HandModel, basis: SynergyBasis, targets: TargetMap,
                    postures: np.ndarray, robot_pcs: int | None = None, iterations: int = 25) -> SynergyMap:
    """Corpus postures → human α and robot q (IK onto the mapped fingertips, warm-started along the
    corpus) → robot PCA → least-squares α → α_r."""
    n = len(postures)
    Q = np.empty((n, robot.n))
    q = robot.clamp(np.zeros(robot.n))
    theta = np.zeros(28)
    T = np.empty((n, len(robot.finger_names), 3))
    for i, post in enumerate(postures):
        theta[N_POSE:] = post
        T[i] = targets.targets(human_tip_vectors(human, theta, robot.human_fingers))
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
    err = np.mean([np.linalg.norm(robot.fingertips(ql) - t, axis=1).mean() for ql, t in zip(q_lin[::5], T[::5])]) * 1000
    cum = np.cumsum(vals) / max(vals.sum(), 1e-12)
    return SynergyMap(mu, W, vals, A, a0, float(err), cum)


def load_or_fit_map(robot: RobotHand, human: HandModel, basis: SynergyBasis, targets: TargetMap,
                    postures_fn, cache: bool = True) -> SynergyMap:
    key = f"{robot.config.digest()}-{basis.provenance.get('digest', 'x')}-{basis.pcs}-v{MAP_VERSION}"
    path = cache_dir() / f"retarget-{robot.name}-{key}.npz"
    if cache and path.is_file():
        try:
            with np.load(path) as z:
                return SynergyMap(z["mean"], z["W"], z["eigenvalues"], z["A"], z["a0"], float(z["err"]), z["cum"])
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
                     err=sm.fingertip_error_mm, cum=sm.explained_variance)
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
    config's ``refine_iterations``) or "ik".
    ``cutoff_hz``: first-order low-pass on q (lag ≈ 1 / (2π f_c)); ``max_velocity`` rad/s.
    """

    def __init__(self, config: str | Path | RobotHandConfig, method: str = "synergy", refine: int | None = None,
                 cutoff_hz: float = 8.0, max_velocity: float = 6.0, basis: SynergyBasis | None = None,
                 human: HandModel | None = None, cache: bool = True) -> None:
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
        self.map = None
        if method == "synergy":
            from tracker.model.posture_corpus import grasp_corpus

            self.map = load_or_fit_map(self.robot, self.human, self.basis, self.targets, grasp_corpus, cache)
        self.reset()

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
            t = self.targets.targets(human_tip_vectors(self.human, theta, self.robot.human_fingers))
            return ik_solve(self.robot, t, q0, iterations=10), None
        a = self.basis.to_alpha(theta)[N_POSE:] if alpha is None else np.asarray(alpha)[N_POSE:]
        ar = self.map.A @ a + self.map.a0
        q = self.robot.clamp(self.map.mean + self.map.W @ ar)
        if self.refine > 0:
            t = self.targets.targets(human_tip_vectors(self.human, theta, self.robot.human_fingers))
            q = ik_solve(self.robot, t, q, iterations=self.refine)
        return q, ar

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
