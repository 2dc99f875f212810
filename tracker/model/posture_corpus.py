"""The project's own posture corpus: a grasp taxonomy with the natural coupling of finger joints.

Twenty-four grasps and gestures after the GRASP taxonomy (Feix et al.) and common hand signs, each
given by how far each finger closes (0 open … 1 closed), the spread of the fingers and the thumb's
configuration. Joint angles follow the hand's couplings: PIP ≈ 1.1 × closing, DIP ≈ 2/3 PIP (the
tendon coupling), MCP leading in power grasps and lagging in precision ones; ring and pinky partly
follow the middle finger (the shared flexor). Each grasp is sampled with variation (seeded), and
transitions between grasps are added, so that the corpus covers the motion between postures too.
The shipped default synergy basis is fitted to it by ``teleop synergies fit corpus``.
"""
from __future__ import annotations

import numpy as np

from tracker.model.hand_model import FINGERS, HandModel, N_POSE, POSTURE_NAMES

CORPUS_NAME = "grasp-taxonomy-v1"

# name: (index, middle, ring, pinky closing 0..1, MCP share (1 power .. 0.4 precision),
#        spread deg, thumb cmc_flex, cmc_abd, mcp_flex, ip_flex deg)
GRASPS: dict[str, tuple] = {
    "flat_open": (0.0, 0.0, 0.0, 0.0, 1.0, 0, -10, 5, 0, 0),
    "spread_open": (0.0, 0.0, 0.0, 0.0, 1.0, 12, -15, 30, 0, 0),
    "relaxed": (0.25, 0.3, 0.35, 0.4, 0.8, 3, 10, 10, 10, 10),
    "large_diameter": (0.45, 0.5, 0.5, 0.5, 1.0, 2, 25, 35, 15, 10),
    "small_diameter": (0.75, 0.8, 0.8, 0.8, 1.0, 0, 35, 25, 30, 20),
    "medium_wrap": (0.6, 0.65, 0.65, 0.7, 1.0, 1, 30, 30, 25, 15),
    "power_sphere": (0.5, 0.55, 0.6, 0.65, 0.9, 10, 30, 40, 20, 15),
    "fist": (0.95, 1.0, 1.0, 1.0, 1.0, 0, 40, 10, 45, 30),
    "index_finger_extension": (0.1, 0.8, 0.85, 0.9, 1.0, 0, 35, 15, 30, 20),
    "precision_disk": (0.4, 0.45, 0.5, 0.55, 0.5, 14, 25, 40, 15, 15),
    "precision_sphere": (0.45, 0.5, 0.55, 0.6, 0.5, 9, 30, 35, 20, 20),
    "tripod": (0.5, 0.5, 0.75, 0.8, 0.5, 2, 30, 25, 20, 20),
    "prismatic_2_finger": (0.45, 0.45, 0.85, 0.9, 0.4, 0, 30, 20, 15, 15),
    "prismatic_4_finger": (0.35, 0.4, 0.45, 0.5, 0.5, 0, 30, 20, 15, 10),
    "tip_pinch": (0.55, 0.7, 0.8, 0.85, 0.5, 0, 35, 20, 25, 30),
    "palmar_pinch": (0.4, 0.3, 0.35, 0.4, 0.6, 2, 30, 25, 20, 10),
    "lateral_pinch": (0.7, 0.8, 0.85, 0.9, 0.9, 0, 5, 5, 20, 10),
    "writing_tripod": (0.5, 0.55, 0.85, 0.9, 0.5, 0, 25, 20, 20, 25),
    "hook": (0.6, 0.6, 0.6, 0.6, 0.2, 0, -5, 5, 0, 0),
    "point": (0.0, 0.9, 0.95, 0.95, 1.0, 0, 35, 10, 40, 25),
    "victory": (0.0, 0.0, 0.95, 0.95, 1.0, 10, 35, 10, 40, 25),
    "ok_sign": (0.6, 0.1, 0.1, 0.1, 0.5, 6, 30, 20, 25, 20),
    "thumbs_up": (0.95, 1.0, 1.0, 1.0, 1.0, 0, -15, 25, 0, 0),
    "call_me": (0.0, 0.95, 0.95, 0.0, 1.0, 12, -15, 35, 0, 0),
}


def grasp_posture(spec: tuple, rng: np.random.Generator | None = None, jitter: float = 0.0) -> np.ndarray:
    """The 22 posture angles (radians) of one grasp spec, optionally varied."""
    ci, cm, cr, cp, mcp_share, spread, t_cf, t_ca, t_mf, t_if = spec
    closing = np.array([ci, cm, cr, cp], dtype=float)
    if rng is not None and jitter > 0:
        closing = np.clip(closing + rng.normal(0, 0.12 * jitter, 4), 0.0, 1.05)
        # the shared flexor: ring and pinky partly follow the middle finger
        closing[2] = np.clip(0.7 * closing[2] + 0.3 * closing[1] + rng.normal(0, 0.03 * jitter), 0, 1.05)
        closing[3] = np.clip(0.7 * closing[3] + 0.3 * closing[2] + rng.normal(0, 0.03 * jitter), 0, 1.05)
        mcp_share = float(np.clip(mcp_share + rng.normal(0, 0.1 * jitter), 0.2, 1.0))
        spread = spread + rng.normal(0, 4.0 * jitter)
        t_cf, t_ca, t_mf, t_if = np.array([t_cf, t_ca, t_mf, t_if]) + rng.normal(0, 7.0 * jitter, 4)
    q = np.zeros(22)
    idx = {n: i for i, n in enumerate(POSTURE_NAMES)}
    fan = {"index": 1.0, "middle": 0.0, "ring": -0.7, "pinky": -1.3}
    for f, c in zip(FINGERS[1:], closing):
        pip = 100.0 * c
        q[idx[f"{f}_mcp_flex"]] = np.radians(90.0 * c * mcp_share)
        q[idx[f"{f}_pip_flex"]] = np.radians(pip)
        q[idx[f"{f}_dip_flex"]] = np.radians(pip * 2.0 / 3.0)  # the DIP-PIP tendon coupling
        # fingers close together as they flex (the spread shrinks)
        q[idx[f"{f}_mcp_abd"]] = np.radians(fan[f] * spread * (1.0 - 0.6 * c))
    q[idx["thumb_cmc_flex"]] = np.radians(t_cf)
    q[idx["thumb_cmc_abd"]] = np.radians(t_ca)
    q[idx["thumb_mcp_flex"]] = np.radians(t_mf)
    q[idx["thumb_ip_flex"]] = np.radians(t_if)
    return q


def grasp_corpus(samples_per_grasp: int = 40, transitions: int = 60, seed: int = 0) -> np.ndarray:
    """(N, 22) postures: every grasp varied ``samples_per_grasp`` times, plus ``transitions``
    blends between random pairs of grasps; clipped to the hand model's joint limits."""
    rng = np.random.default_rng(seed)
    names = list(GRASPS)
    rows = []
    for name in names:
        rows.append(grasp_posture(GRASPS[name]))
        for _ in range(samples_per_grasp - 1):
            rows.append(grasp_posture(GRASPS[name], rng, 1.0))
    for _ in range(transitions):
        a, b = rng.choice(len(names), 2, replace=False)
        s = rng.uniform(0.2, 0.8)
        rows.append((1 - s) * grasp_posture(GRASPS[names[a]], rng, 0.5) + s * grasp_posture(GRASPS[names[b]], rng, 0.5))
    X = np.array(rows)
    m = HandModel()
    return np.clip(X, m.lower[N_POSE:], m.upper[N_POSE:])
