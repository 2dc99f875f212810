"""Human pinch postures and how close a robot hand's fingertips come in them.

``human_pinch(finger, gap)``: the human hand model's posture (θ, 28) with its thumb tip ``gap``
metres from the tip of ``finger`` (index, middle, ring or pinky), found from the "pinch" gesture by
moving only the thumb and that finger (bounded least squares, near the gesture). Used by the pinch
benchmark (benchmarks/retarget.py), the tests, the picture sheet and ``teleop hands check``.

``calibrate_contact(retargeter)``: where a robot's pinch aims. Its tip frames sit inside the
fingertip geometry, so touching fingertips have their tip frames some distance apart: first the
fingertip capsules' (``CapsuleSet.contact``), then, per thumb/finger pair, corrected on the exact
geometry (coal) in a 5 mm human pinch until the fingertip surfaces are CONTACT_AIM_MM apart.
"""
from __future__ import annotations

import logging
from functools import lru_cache

import numpy as np

from tracker.paths import cache_dir

from tracker.model.hand_model import FINGERS, N_PARAMS, N_POSE, HandModel
from tracker.model.postures import GESTURES

from .calibration import HUMAN_TIP

log = logging.getLogger(__name__)

CONTACT_AIM_MM = 0.5  # the fingertip surfaces' gap a closed pinch aims at
CONTACT_VERSION = 2


def _finger_params(finger: str) -> list[int]:
    i = FINGERS.index(finger)
    return [N_POSE + 2 + 4 * i + k for k in range(4)]


def human_pinch(finger: str, gap: float = 0.005, model: HandModel | None = None) -> np.ndarray:
    if model is None:
        return _default_pinch(finger, float(gap)).copy()
    return _human_pinch(finger, gap, model)


@lru_cache(maxsize=32)
def _default_pinch(finger: str, gap: float) -> np.ndarray:
    return _human_pinch(finger, gap, HandModel())


def _human_pinch(finger: str, gap: float, model: HandModel) -> np.ndarray:
    if finger == "thumb" or finger not in FINGERS:
        raise ValueError(f"a pinch is the thumb against index, middle, ring or pinky, got {finger!r}")
    return _close_tips(np.asarray(GESTURES["pinch"], float), {finger: gap}, model)


def _close_tips(posture: np.ndarray, gaps: dict[str, float], model: HandModel) -> np.ndarray:
    """θ (28) from the 22 posture angles with the thumb tip ``gaps[f]`` from each finger f's tip,
    moving only the thumb and those fingers (bounded least squares, near the posture)."""
    from scipy.optimize import least_squares

    theta = np.zeros(N_PARAMS)
    theta[N_POSE:] = posture
    free = _finger_params("thumb") + [k for f in gaps for k in _finger_params(f)]
    lo, hi = model.lower[free], model.upper[free]
    x0 = np.clip(theta[free].copy(), lo, hi)

    def res(x):
        th = theta.copy()
        th[free] = x
        kp = model.keypoints(th)
        d = [np.linalg.norm(kp[4] - kp[HUMAN_TIP[f]]) - g for f, g in gaps.items()]
        return np.concatenate([np.array(d) * 100.0, 0.05 * (x - x0)])

    sol = least_squares(res, x0, bounds=(lo, hi), xtol=1e-10, ftol=1e-10)
    theta[free] = sol.x
    return theta


#: a three-jaw chuck's start (degrees): index and middle curled towards the thumb, ring and little away
_TRIPOD_DEG = {"index_mcp_flex": 45, "index_pip_flex": 40, "index_dip_flex": 20, "index_mcp_abd": -4,
               "middle_mcp_flex": 45, "middle_pip_flex": 45, "middle_dip_flex": 20, "middle_mcp_abd": 4,
               "ring_mcp_flex": 70, "ring_pip_flex": 80, "ring_dip_flex": 50,
               "pinky_mcp_flex": 70, "pinky_pip_flex": 80, "pinky_dip_flex": 50,
               "thumb_cmc_flex": 35, "thumb_cmc_abd": 15, "thumb_mcp_flex": 20, "thumb_ip_flex": 15}


@lru_cache(maxsize=4)
def _default_tripod(gap: float) -> np.ndarray:
    from tracker.model.hand_model import POSTURE_NAMES

    q = np.zeros(len(POSTURE_NAMES))
    for k, v in _TRIPOD_DEG.items():
        q[POSTURE_NAMES.index(k)] = np.radians(v)
    return _close_tips(q, {"index": gap, "middle": gap}, HandModel())


def human_tripod(gap: float = 0.008) -> np.ndarray:
    """The human hand model's tripod (θ, 28): the thumb tip ``gap`` metres from both the index and
    the middle fingertip (the three meet, as in holding a pen or a small ball)."""
    return _default_tripod(float(gap)).copy()


def tip_gaps(robot_tips: np.ndarray, human_fingers: list[str]) -> dict[str, float]:
    """Robot thumb tip to each other fingertip (m), by the human finger it follows."""
    t = human_fingers.index("thumb")
    return {h: float(np.linalg.norm(robot_tips[t] - robot_tips[i])) for i, h in enumerate(human_fingers) if i != t}


def _settle(rt, theta: np.ndarray, frames: int = 3) -> np.ndarray:
    rt.q_raw = rt.targets.open_q.copy()
    for _ in range(frames):
        q, _ = rt.solve(theta)
        rt.q_raw = q
    return q


def calibrate_contact(rt, rounds: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """(contact (F, F), touch (F, F)) for a ``Retargeter``: the tip-frame distance its pinch aims at
    and how far the pinching fingertips' capsules may overlap, per thumb/finger pair, so that in a
    5 mm human pinch the fingertip surfaces (the URDF's collision geometry, coal) end CONTACT_AIM_MM
    apart. A pair the hand cannot close (its joint limits hold it apart) keeps the capsules' values.
    Sets them on ``rt`` (``rt.contact``, ``rt.collision.touch``)."""
    from .collision import CapsuleSet, CollisionChecker

    h = rt.robot
    caps = rt.collision or CapsuleSet.build(h, rt.targets.open_q)
    C, touch = caps.contact.copy(), caps.touch.copy()
    rt.contact = C
    if rt.collision is not None:
        rt.collision.touch = touch
    if "thumb" not in h.human_fingers:
        return C, touch
    try:
        cc = CollisionChecker(h)
    except Exception as e:  # noqa: BLE001 - no coal or no collision geometry: the capsules' values
        log.info("%s: pinch contact from the capsules alone (%s)", h.config.urdf, e)
        return C, touch
    t = h.human_fingers.index("thumb")
    for j, f in enumerate(h.human_fingers):
        if j == t or f not in FINGERS or f == "thumb":
            continue
        th = human_pinch(f, 0.005)
        tip = caps._tip_pairs[(t, j)]
        for _ in range(rounds):
            q = _settle(rt, th)
            g = cc.tip_gap_mm(q, t, j)
            err = (g - CONTACT_AIM_MM) / 1000.0
            if not np.isfinite(g) or abs(err) < 0.0005:
                break
            tips = h.fingertips(q)
            at_aim = np.linalg.norm(tips[t] - tips[j]) <= C[t, j] + 0.001
            at_caps = rt.collision is not None and tip.any() and caps.distances(q)[tip].min() <= -touch[t, j] + 0.0005
            if not (at_aim or at_caps):
                break  # neither the aim nor the capsules held the tips apart: the hand's reach
            C[t, j] = C[j, t] = max(C[t, j] - err, 0.0)
            touch[t, j] = touch[j, t] = min(touch[t, j] + err, caps.contact[t, j] + 0.001)
        log.debug("%s: %s pinch contact at %.1f mm (capsule overlap %.1f mm)", h.name, f, C[t, j] * 1000,
                  touch[t, j] * 1000)
    return C, touch


def load_or_calibrate_contact(rt, cache: bool = True) -> np.ndarray:
    """``calibrate_contact`` through the cache (keyed like the synergy map); returns ``rt.contact``."""
    import hashlib

    caps = rt.collision
    shape = "none" if caps is None else hashlib.sha1(np.round(np.concatenate(
        [caps.A.ravel(), caps.B.ravel(), caps.radius]), 6).tobytes()).hexdigest()[:10]
    key = (f"{rt.robot.config.digest()}-{rt.basis.provenance.get('digest', 'x')}-{rt.method}-{rt.refine}-"
           f"{shape}-v{CONTACT_VERSION}")
    path = cache_dir() / f"pinch-contact-{rt.robot.name}-{key}.npz"
    if cache and path.is_file():
        try:
            with np.load(path) as z:
                rt.contact = z["contact"]
                if rt.collision is not None:
                    rt.collision.touch = z["touch"]
                return rt.contact
        except (OSError, ValueError, KeyError):
            log.warning("ignoring unreadable pinch contact cache %s", path)
    C, touch = calibrate_contact(rt)
    if cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, contact=C, touch=touch)
        except OSError:
            pass
    return C
