"""Builds the table of initial poses (``tracker.fit.proposals``) from renders of the tracker's own
model: postures of the grasp corpus and the named gestures (jittered), random orientations (the
forearm never pointing at the camera), 0.45-1.1 m away, hands ×0.9-1.1, with the Kinect sensor
model; each render segmented and described exactly as a live frame is.

    python -m tracker.sim.proposal_table --out tracker/data/init_proposals.npz   (make proposals)
"""
from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation

from tracker.camera import KINECT_V1
from tracker.fit.proposals import DEFAULT_TABLE, VERSION, DescriptorConfig, ProposalTable, hand_descriptors, \
    pose_to_frame
from tracker.fit.segmentation import HandSegmenter
from tracker.frame import Frame
from tracker.model.hand_model import N_POSE, HandModel, HandShape, palm_centre
from tracker.model.posture_corpus import grasp_corpus
from tracker.model.postures import GESTURES
from tracker.sim.kinect_noise import KinectNoiseModel
from tracker.sim.render import SyntheticKinect

log = logging.getLogger(__name__)

#: palm-centre distances from the camera (metres) and the hands' scales rendered
DISTANCE = (0.45, 1.10)
SCALES = (0.9, 1.0, 1.1)


def signature(renders: int, seed: int, config: DescriptorConfig) -> str:
    """What the table was built from (stored in it; the tests check the shipped table against it).
    Changes to the renderer, the segmentation or the corpus also call for ``make proposals``."""
    return (f"v{VERSION} renders={renders} seed={seed} grid={config.grid} half={config.half} clip={config.clip} "
            f"points={config.points} distance={DISTANCE} scales={SCALES} gesture_jitter_deg=6")


def postures(rng: np.random.Generator) -> np.ndarray:
    """(N, 22): the grasp corpus and the named gestures, each gesture 20 times jittered by 6°."""
    rows = [grasp_corpus(samples_per_grasp=20, transitions=80, seed=int(rng.integers(1 << 30)))]
    for g in GESTURES.values():
        rows.append(np.asarray(g)[None] + np.radians(6.0) * rng.standard_normal((20, len(g))))
    return np.concatenate(rows)


def _orientation(rng: np.random.Generator) -> np.ndarray:
    while True:
        R = Rotation.random(random_state=rng).as_matrix()
        if -R[2, 0] > -0.3:  # the forearm (the root's -x) does not point at the camera
            return R


def build(n: int, seed: int = 0, config: DescriptorConfig = DescriptorConfig(), progress=None) -> ProposalTable:
    """``n`` renders described; renders the segmentation does not find the hand in are skipped."""
    rng = np.random.default_rng(seed)
    P = postures(rng)
    intr = KINECT_V1
    renderers = {}
    for s in SCALES:
        model = HandModel(HandShape().variant(scale=s))
        renderers[s] = (model, SyntheticKinect(model, intr, KinectNoiseModel(enabled=True)))
    seg = HandSegmenter()
    desc, poses = [], []
    tried = 0
    t0 = time.monotonic()
    while len(desc) < n:
        tried += 1
        model, renderer = renderers[SCALES[int(rng.integers(len(SCALES)))]]
        th = np.zeros(N_POSE + P.shape[1])
        th[N_POSE:] = P[int(rng.integers(len(P)))]
        th = model.clamp(th)
        R = _orientation(rng)
        th[3:6] = Rotation.from_matrix(R).as_rotvec()
        z = rng.uniform(*DISTANCE)
        want = np.array([rng.uniform(-0.25, 0.25) * z, rng.uniform(-0.15, 0.15) * z, z])
        th[0:3] = want - palm_centre(model.keypoints(th))
        r = renderer.render(th, rng)
        frame = Frame(0, r.depth, intr, r.color)
        s = seg(frame)
        if s.status != "hand" or np.linalg.norm(s.palm_center - want) > 0.08:
            continue
        [(fr, q)] = hand_descriptors(s.points, s.palm_center, config)
        desc.append(q)
        poses.append(pose_to_frame(th, fr))
        if progress is not None and len(desc) % 500 == 0:
            progress(len(desc), tried, time.monotonic() - t0)
    return ProposalTable(np.array(desc), np.array(poses), config, "right", f"renders seed {seed}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tracker.sim.proposal_table",
                                 description="Build the tracker's table of initial poses from renders of its model.")
    ap.add_argument("--out", default=str(DEFAULT_TABLE), help="the .npz to write (default: the shipped table)")
    ap.add_argument("-n", type=int, default=8000, help="described renders (default 8000)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    def progress(k, tried, s):
        log.info("%d of %d renders described (%d tried, %.0f s)", k, args.n, tried, s)

    table = build(args.n, args.seed, progress=progress)
    table.save(args.out, seed=args.seed, renders=args.n, signature=signature(args.n, args.seed, table.config))
    log.info("wrote %s: %d entries", args.out, len(table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
