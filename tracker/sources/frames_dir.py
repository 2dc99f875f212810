"""The frames directory (DESIGN.md contract): read and write.

    DIR/camera.yaml        width, height, fx, fy, cx, cy, depth_scale (metres per unit)
                           optional: color: {fx, fy, cx, cy, width, height}, depth_to_color: 4x4,
                           registered: true|false
    DIR/depth/000000.png   16-bit single-channel PNG, 0 = no measurement
    DIR/color/000000.png   optional 8-bit RGB PNG of the same index
    DIR/groundtruth.jsonl  optional: {"frame": i, "keypoints_m": [[x,y,z] x 21], "theta": [28]}

For data sets laid out otherwise (e.g. the SR305 sequences, PNGs directly in the folder and no
camera.yaml), pass ``camera=`` a camera YAML file; depth PNGs are then taken from ``DIR/depth`` if
it exists, else from ``DIR`` itself, in numeric order of their names.
"""
from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
import yaml
from PIL import Image

from tracker.camera import Intrinsics
from tracker.errors import FrameError, InputError, load_yaml_mapping
from tracker.frame import FRAME_PERIOD_NS, Frame, GroundTruth
from tracker.pointcloud import register_color_to_depth

log = logging.getLogger(__name__)

_REQUIRED = ("width", "height", "fx", "fy", "cx", "cy", "depth_scale")


@dataclass(frozen=True)
class CameraConfig:
    """A camera.yaml: depth intrinsics, depth scale (metres per unit) and optional colour camera."""

    depth: Intrinsics
    depth_scale: float
    color: Intrinsics | None = None
    depth_to_color: np.ndarray | None = None
    registered: bool = True

    def to_dict(self) -> dict:
        d = {**self.depth.to_dict(), "depth_scale": self.depth_scale, "registered": self.registered}
        if self.color is not None:
            d["color"] = self.color.to_dict()
        if self.depth_to_color is not None:
            d["depth_to_color"] = np.asarray(self.depth_to_color).tolist()
        return d


def _number(doc: dict, key: str, where: str) -> float:
    if key not in doc:
        raise InputError(f"{where}: missing field '{key}'")
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{where}: field '{key}' must be a number, got {v!r}")
    return float(v)


def _intrinsics(doc: dict, where: str) -> Intrinsics:
    vals = {k: _number(doc, k, where) for k in ("width", "height", "fx", "fy", "cx", "cy")}
    try:
        return Intrinsics(int(vals["width"]), int(vals["height"]), vals["fx"], vals["fy"], vals["cx"], vals["cy"])
    except InputError as e:
        raise InputError(f"{where}: {e}") from e


def load_camera_yaml(path: str | Path) -> CameraConfig:
    """Read a camera.yaml; every error names the file and the field."""
    path = Path(path)
    known = set(_REQUIRED) | {"color", "depth_to_color", "registered", "name", "notes"}
    doc = load_yaml_mapping(path, "camera file", known)
    depth = _intrinsics(doc, str(path))
    scale = _number(doc, "depth_scale", str(path))
    if not scale > 0:
        raise InputError(f"{path}: field 'depth_scale' must be positive (metres per unit), got {scale}")
    color = None
    if doc.get("color") is not None:
        if not isinstance(doc["color"], dict):
            raise InputError(f"{path}: field 'color' must be a mapping of intrinsics")
        color = _intrinsics(doc["color"], f"{path}: color")
    T = None
    if doc.get("depth_to_color") is not None:
        T = np.asarray(doc["depth_to_color"], dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(f"{path}: field 'depth_to_color' must be a finite 4x4 matrix")
    registered = doc.get("registered", True)
    if not isinstance(registered, bool):
        raise InputError(f"{path}: field 'registered' must be true or false")
    if not registered and (color is None or T is None):
        raise InputError(f"{path}: 'registered: false' needs both 'color' and 'depth_to_color'")
    return CameraConfig(depth, scale, color, T, registered)


def _numeric_key(p: Path):
    m = re.search(r"(\d+)", p.stem)
    return (int(m.group(1)) if m else -1, p.name)


def read_depth_png(path: Path, scale: float, intr: Intrinsics | None = None) -> np.ndarray:
    """A 16-bit depth PNG as float32 metres (0 = no measurement); clear errors for anything else."""
    try:
        with Image.open(path) as im:
            mode = im.mode
            arr = np.array(im)
    except (OSError, SyntaxError) as e:
        raise FrameError(f"{path}: not a readable PNG ({e})") from e
    if mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise FrameError(f"{path}: depth PNG must be 16-bit single-channel, got mode '{mode}'"
                         + (" (8-bit)" if mode in ("L", "P", "RGB", "RGBA", "LA") else ""))
    if arr.ndim != 2:
        raise FrameError(f"{path}: depth PNG must have one channel, got shape {arr.shape}")
    if mode == "I" and (arr.min() < 0 or arr.max() > 65535):
        raise FrameError(f"{path}: depth values outside 16 bits")
    if intr is not None and arr.shape != (intr.height, intr.width):
        raise FrameError(f"{path}: image is {arr.shape[1]}x{arr.shape[0]}, camera.yaml says {intr.width}x{intr.height}")
    return (arr.astype(np.float32) * np.float32(scale))


class FramesDirSource:
    """Frames from a frames directory (or a folder of depth PNGs plus a camera YAML)."""

    def __init__(self, path: str | Path, camera: str | Path | None = None, frames: int | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"frames directory not found: {self.path}")
        cam_path = Path(camera) if camera else self.path / "camera.yaml"
        if not cam_path.is_file():
            raise InputError(f"{self.path}: no camera.yaml (give one with --camera FILE)")
        self.camera = load_camera_yaml(cam_path)
        self.intrinsics = self.camera.depth
        depth_dir = self.path / "depth" if (self.path / "depth").is_dir() else self.path
        self.depth_files = sorted(depth_dir.glob("*.png"), key=_numeric_key)
        if not self.depth_files:
            raise InputError(f"{self.path}: no depth frames (expected {depth_dir}/*.png)")
        if frames is not None:
            self.depth_files = self.depth_files[:frames]
        self.color_dir = self.path / "color"
        self.groundtruth = self._read_groundtruth(self.path / "groundtruth.jsonl")

    def _read_groundtruth(self, path: Path) -> dict[int, GroundTruth]:
        out: dict[int, GroundTruth] = {}
        if not path.is_file():
            return out
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                kp = np.asarray(rec["keypoints_m"], dtype=float) if rec.get("keypoints_m") is not None else None
                th = np.asarray(rec["theta"], dtype=float) if rec.get("theta") is not None else None
                i = int(rec["frame"])
            except (ValueError, KeyError, TypeError) as e:
                raise InputError(f"{path}:{n}: bad ground-truth record ({e})") from e
            if kp is not None and kp.shape != (21, 3):
                raise InputError(f"{path}:{n}: field 'keypoints_m' must be 21 x 3")
            out[i] = GroundTruth(th, kp, bool(rec.get("visible", kp is not None)))
        return out

    def __len__(self) -> int:
        return len(self.depth_files)

    def frame(self, k: int) -> Frame:
        f = self.depth_files[k]
        depth = read_depth_png(f, self.camera.depth_scale, self.intrinsics)
        idx = _numeric_key(f)[0]
        idx = k if idx < 0 else idx
        color = None
        cpath = self.color_dir / f.name
        if cpath.is_file():
            with Image.open(cpath) as im:
                if im.mode != "RGB":
                    raise FrameError(f"{cpath}: colour PNG must be 8-bit RGB, got mode '{im.mode}'")
                color = np.array(im)
            if not self.camera.registered:
                color = register_color_to_depth(depth, self.intrinsics, color, self.camera.color,
                                                self.camera.depth_to_color)
        return Frame(idx, depth, self.intrinsics, color, k * FRAME_PERIOD_NS, self.groundtruth.get(idx),
                     {"path": str(f)})

    def __iter__(self) -> Iterator[Frame]:
        for k in range(len(self.depth_files)):
            yield self.frame(k)


def write_frames_dir(frames: Iterable[Frame], out: str | Path, depth_scale: float = 0.001,
                     progress=None) -> int:
    """Write frames as a frames directory; returns the number written. Depth is stored as
    round(depth / depth_scale) in a 16-bit PNG (0 stays 0)."""
    out = Path(out)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    n = 0
    gt_lines = []
    intr = None
    for fr in frames:
        if intr is None:
            intr = fr.intrinsics
            cam = CameraConfig(intr, depth_scale)
            (out / "camera.yaml").write_text(yaml.safe_dump(cam.to_dict(), sort_keys=False))
        units = np.rint(fr.depth / depth_scale)
        if units.max(initial=0) > 65535:
            raise FrameError(f"frame {fr.index}: depth beyond 16 bits at depth_scale {depth_scale}")
        name = f"{fr.index:06d}.png"
        Image.fromarray(units.astype(np.uint16)).save(out / "depth" / name)
        if fr.color is not None:
            (out / "color").mkdir(exist_ok=True)
            Image.fromarray(fr.color).save(out / "color" / name)
        if fr.groundtruth is not None:
            g = fr.groundtruth
            gt_lines.append(json.dumps({"frame": fr.index,
                                        "keypoints_m": np.round(g.keypoints_m, 6).tolist() if g.visible else None,
                                        "theta": np.round(g.theta, 8).tolist(), "visible": g.visible}))
        n += 1
        if progress is not None:
            progress()
    if gt_lines:
        (out / "groundtruth.jsonl").write_text("\n".join(gt_lines) + "\n")
    return n
