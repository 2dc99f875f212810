"""Discriminative initial poses: the segmented hand's depth, seen in a frame of its own, looked up
among rendered hands whose poses are known (nearest neighbours), so that initialisation starts
in the basin of a posture it could not reach from its few fixed ones (a pointing hand, a victory
sign, a thumb up).

The frame of a hand (``canonical_frame``): origin the segmented palm centre, z the camera's view
ray through it, x the points' first principal axis across that ray (either way: both are looked
up), y = z × x. The descriptor (``describe``): the nearest surface's depth relative to the palm
centre (metres, clipped to ±``clip``) on a ``grid`` × ``grid`` raster over ±``half`` metres of x
and y; cells with no points read ``clip`` (free space behind the hand). A pose is stored relative to
that frame, so a match gives the global pose as well as the posture.

The table is built from renders of the tracker's own model by ``tracker.sim.proposal_table`` (run
by ``make proposals``) and shipped as ``tracker/data/init_proposals.npz``; it is judged on the
held-out suites, which another renderer draws."""
from __future__ import annotations

import logging
import zipfile
import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

from tracker.errors import InputError
from tracker.model.hand_model import N_PARAMS, N_POSE
from tracker.model.rotations import exp_so3, log_so3, perpendicular
from tracker.stats import evenly

log = logging.getLogger(__name__)

#: Bumped when the descriptor changes: a table built for another version is refused.
VERSION = 1
DEFAULT_TABLE = Path(__file__).resolve().parents[1] / "data" / "init_proposals.npz"


@dataclass(frozen=True)
class DescriptorConfig:
    grid: int = 16  # cells per side
    half: float = 0.12  # metres from the palm centre to the raster's edge
    clip: float = 0.10  # metres: depth offsets clipped to ±clip; empty cells read +clip
    points: int = 1500  # segmented points used (evenly subsampled)


class HandFrame(NamedTuple):
    R: np.ndarray  # (3, 3) columns x, y, z of the hand's frame in the camera frame
    origin: np.ndarray  # (3,) the palm centre, camera frame, metres


def canonical_frame(origin: np.ndarray, axis: np.ndarray) -> HandFrame:
    """The hand's frame from its palm centre and its long axis (camera frame)."""
    v = origin / np.linalg.norm(origin)
    x = axis - (axis @ v) * v
    if np.linalg.norm(x) < 1e-6:  # the long axis along the view ray: any direction across it
        x = perpendicular(v)
    x = x / np.linalg.norm(x)
    y = np.cross(v, x)
    return HandFrame(np.stack([x, y, v], axis=1), np.asarray(origin, dtype=float))


def describe(points: np.ndarray, frame: HandFrame, cfg: DescriptorConfig = DescriptorConfig()) -> np.ndarray:
    """(grid², ) float32: the nearest depth per cell of the hand's raster (see the module doc)."""
    local = (evenly(points, cfg.points) - frame.origin) @ frame.R
    g = cfg.grid
    ij = np.floor((local[:, :2] + cfg.half) / (2 * cfg.half) * g).astype(np.int64)
    ok = np.all((ij >= 0) & (ij < g), axis=1)
    out = np.full(g * g, cfg.clip, dtype=np.float64)
    np.minimum.at(out, ij[ok, 1] * g + ij[ok, 0], np.clip(local[ok, 2], -cfg.clip, cfg.clip))
    return out.astype(np.float32)


def hand_descriptors(points: np.ndarray, origin: np.ndarray, cfg: DescriptorConfig = DescriptorConfig(),
                     signs: tuple = (1.0,)) -> list[tuple[HandFrame, np.ndarray]]:
    """A segmented hand (points, palm centre: camera frame, metres) described in its own frame,
    once per direction of its long axis in ``signs``: [(frame, descriptor)]. The one way a hand is
    described, for the table's renders and for live frames alike."""
    axis = long_axis(points)
    out = []
    for sign in signs:
        fr = canonical_frame(origin, sign * axis)
        out.append((fr, describe(points, fr, cfg)))
    return out


def long_axis(points: np.ndarray) -> np.ndarray:
    """The points' first principal axis (unit; its sign is arbitrary)."""
    return np.linalg.svd(points - points.mean(axis=0), full_matrices=False)[2][0]


def pose_to_frame(theta: np.ndarray, frame: HandFrame) -> np.ndarray:
    """θ (28, camera frame) → (rotation vector, translation, posture) relative to the hand's frame."""
    R = frame.R.T @ exp_so3(theta[3:6])
    t = frame.R.T @ (theta[0:3] - frame.origin)
    return np.concatenate([log_so3(R), t, theta[N_POSE:]])


def pose_from_frame(rel: np.ndarray, frame: HandFrame) -> np.ndarray:
    """The inverse of ``pose_to_frame``: θ (28) in the camera frame."""
    th = np.empty(N_POSE + len(rel) - 6)
    th[3:6] = log_so3(frame.R @ exp_so3(rel[0:3]))
    th[0:3] = frame.origin + frame.R @ rel[3:6]
    th[N_POSE:] = rel[6:]
    return th


_FIELDS = ("version", "grid", "half", "clip", "points", "side", "descriptors", "poses")


@lru_cache(maxsize=4)
def _load_cached(cls, path: Path, stamp) -> "ProposalTable":
    return cls._read(path)


class ProposalTable:
    """Descriptors of rendered hands and their poses relative to each hand's frame."""

    def __init__(self, descriptors: np.ndarray, poses: np.ndarray, config: DescriptorConfig, side: str = "right",
                 source: str = "") -> None:
        self.descriptors = np.array(descriptors, dtype=np.float32, order="C")  # copies: frozen below
        self.poses = np.array(poses, dtype=np.float64)
        self.config = config
        self.side = side
        self.source = source
        self._sq = np.einsum("ij,ij->i", self.descriptors, self.descriptors)
        for a in (self.descriptors, self.poses, self._sq):
            a.setflags(write=False)  # one table is shared by every tracker of the process

    def __len__(self) -> int:
        return len(self.descriptors)

    @classmethod
    def load(cls, path: str | Path = DEFAULT_TABLE) -> "ProposalTable":
        """The table in ``path``; loaded once per process and file (its arrays are never changed)."""
        path = Path(path).resolve()
        st = path.stat() if path.is_file() else None
        return _load_cached(cls, path, None if st is None else (st.st_mtime_ns, st.st_size))

    @classmethod
    def _read(cls, path: Path) -> "ProposalTable":
        if not path.is_file():
            raise InputError(f"initial-pose table not found: {path} (build it: make proposals)")
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [f for f in _FIELDS if f not in z.files]
                if missing:
                    raise InputError(f"{path}: not an initial-pose table (no field {', '.join(map(repr, missing))})")
                version = int(z["version"])
                cfg = DescriptorConfig(int(z["grid"]), float(z["half"]), float(z["clip"]), int(z["points"]))
                desc, poses, side = z["descriptors"], z["poses"], str(z["side"])
        except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as e:
            raise InputError(f"{path}: not an initial-pose table ({e})") from e
        if version != VERSION:
            raise InputError(f"{path}: field 'version' is {version}, this tracker reads {VERSION} (rebuild: make proposals)")
        if desc.ndim != 2 or desc.shape[1] != cfg.grid ** 2 or poses.ndim != 2 or len(poses) != len(desc):
            raise InputError(f"{path}: fields 'descriptors' {desc.shape} and 'poses' {poses.shape} do not match "
                             f"a {cfg.grid}x{cfg.grid} grid")
        if poses.shape[1] != N_PARAMS:
            raise InputError(f"{path}: field 'poses' has {poses.shape[1]} columns, a pose has {N_PARAMS}")
        if side not in ("right", "left"):
            raise InputError(f"{path}: field 'side' must be right or left, got {side!r}")
        if not (np.all(np.isfinite(desc)) and np.all(np.isfinite(poses))):
            raise InputError(f"{path}: fields 'descriptors' and 'poses' must be finite")
        return cls(desc, poses, cfg, side, str(path))

    def save(self, path: str | Path, **meta) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        c = self.config
        np.savez_compressed(path, version=VERSION, grid=c.grid, half=c.half, clip=c.clip, points=c.points,
                            side=self.side, descriptors=self.descriptors.astype(np.float16),
                            poses=self.poses.astype(np.float32), **meta)

    def propose(self, points: np.ndarray, origin: np.ndarray, k: int, side: str = "right") -> list[np.ndarray]:
        """Up to ``k`` initial θ (28, camera frame) for a segmented hand: the nearest table entries
        over both directions of its long axis, best first. A hand of the other side than the
        table's is looked up as its mirror image (camera x negated), and the poses found are
        mirrored back: F (R S p + t) = (F R S) p + F t with F = diag(-1, 1, 1) and the model's
        mirror S = diag(1, -1, 1)."""
        if side == self.side:
            return self._propose(points, origin, k)
        F = np.array([-1.0, 1.0, 1.0])
        out = []
        for th in self._propose(points * F, origin * F, k):
            th = th.copy()
            th[3:6] = log_so3(np.diag(F) @ exp_so3(th[3:6]) @ np.diag([1.0, -1.0, 1.0]))
            th[0:3] = th[0:3] * F
            out.append(th)
        return out

    def _propose(self, points: np.ndarray, origin: np.ndarray, k: int) -> list[np.ndarray]:
        best = []
        for fr, q in hand_descriptors(points, origin, self.config, (1.0, -1.0)):
            d2 = self._sq - 2.0 * (self.descriptors @ q) + float(q @ q)
            idx = np.argpartition(d2, min(k, len(d2) - 1))[:k]
            best += [(float(d2[i]), int(i), fr) for i in idx]
        best.sort(key=lambda x: x[0])
        return [pose_from_frame(self.poses[i], fr) for _, i, fr in best[:k]]
