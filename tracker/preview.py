"""PNG previews for a person to look at: depth in colour, the segmentation, keypoints."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from tracker.camera import Intrinsics

_BONES = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (0, 9), (9, 10), (10, 11), (11, 12),
          (0, 13), (13, 14), (14, 15), (15, 16), (0, 17), (17, 18), (18, 19), (19, 20), (5, 9), (9, 13), (13, 17)]


def depth_to_rgb(depth_m: np.ndarray, near: float | None = None, far: float | None = None) -> np.ndarray:
    """Depth (metres, 0 = none) as an RGB image (turbo colour map; black = no data)."""
    from matplotlib import colormaps

    valid = depth_m > 0
    if near is None or far is None:
        v = depth_m[valid]
        near, far = (float(np.percentile(v, 1)), float(np.percentile(v, 99))) if v.size else (0.4, 2.0)
        far = max(far, near + 1e-3)
    t = np.clip((depth_m - near) / (far - near), 0, 1)
    rgb = (colormaps["turbo"](t)[..., :3] * 255).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def overlay_mask(rgb: np.ndarray, mask: np.ndarray, color=(0, 255, 0), alpha: float = 0.5) -> np.ndarray:
    out = rgb.astype(np.float32)
    out[mask] = (1 - alpha) * out[mask] + alpha * np.asarray(color, dtype=np.float32)
    return out.astype(np.uint8)


def draw_keypoints(rgb: np.ndarray, keypoints_m: np.ndarray, intr: Intrinsics, color=(255, 255, 255),
                   radius: int = 3) -> np.ndarray:
    """Draw the 21 keypoints (camera frame, metres) and the hand's skeleton on an image."""
    im = Image.fromarray(rgb)
    dr = ImageDraw.Draw(im)
    uv = intr.project(np.asarray(keypoints_m))
    for a, b in _BONES:
        dr.line([tuple(uv[a]), tuple(uv[b])], fill=color, width=1)
    for u, v in uv:
        dr.ellipse([u - radius, v - radius, u + radius, v + radius], outline=color, width=1)
    return np.asarray(im)


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb).save(path)
    return path


def segmentation_preview(frame, segmentation, keypoints_m=None, palm_m=None) -> np.ndarray:
    """The frame's depth (colour-mapped) with a segmentation's region tinted white, the true
    keypoints (camera frame, metres) in white and the region's palm centre as a magenta disc (the
    point the search places its hypotheses at), for a person to see where it went."""
    img = depth_to_rgb(frame.depth)
    if segmentation is not None and segmentation.status == "hand":
        img = overlay_mask(img, segmentation.mask, (255, 255, 255), 0.45)
    if keypoints_m is not None:
        img = draw_keypoints(img, keypoints_m, frame.intrinsics, (255, 255, 255), radius=2)
    if palm_m is not None:
        im = Image.fromarray(img)
        u, v = frame.intrinsics.project(np.asarray(palm_m, dtype=float)[None])[0]
        ImageDraw.Draw(im).ellipse([u - 7, v - 7, u + 7, v + 7], fill=(255, 0, 255), outline=(0, 0, 0))
        img = np.asarray(im)
    return img


def tile(images: list, columns: int) -> np.ndarray:
    """Equal-sized RGB images in a grid, ``columns`` wide, row by row (the last row padded black)."""
    if not images:
        raise ValueError("tile: no images")
    h, w, _ = images[0].shape
    rows = -(-len(images) // columns)
    out = np.zeros((rows * h, columns * w, 3), np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, columns)
        out[r * h:(r + 1) * h, c * w:(c + 1) * w] = im
    return out


def frame_preview(frame, segmentation=None, keypoints_m=None) -> np.ndarray:
    """Side by side: depth (with the hand mask) | colour (or depth again) with keypoints."""
    left = segmentation_preview(frame, segmentation)
    right = frame.color if frame.color is not None else depth_to_rgb(frame.depth)
    if keypoints_m is not None:
        right = draw_keypoints(right, keypoints_m, frame.intrinsics)
    return np.concatenate([left, right], axis=1)


def model_overlay(frame, model, theta, mesh=None, color=(255, 60, 60), alpha: float = 0.45) -> np.ndarray:
    """The fitted hand model drawn over the frame's depth image (colour-mapped): the posed mesh is
    rasterised into the depth camera; its silhouette is tinted and its outline drawn, and the 21
    keypoints and skeleton on top, for a person to judge the fit."""
    from scipy import ndimage

    from tracker.model.hand_mesh import build_hand_mesh
    from tracker.model.raster import rasterize

    mesh = mesh or build_hand_mesh(model)
    pose = model.forward(theta)
    V = mesh.skinned(pose)
    z, lab, _ = rasterize(V, mesh.faces_oriented, np.ones(len(mesh.faces), dtype=np.int16), frame.intrinsics)
    sil = lab > 0
    img = depth_to_rgb(frame.depth)
    img = overlay_mask(img, sil, color, alpha)
    edge = sil & ~ndimage.binary_erosion(sil)
    img[edge] = color
    return draw_keypoints(img, model.keypoints(pose), frame.intrinsics, (255, 255, 255), radius=2)
