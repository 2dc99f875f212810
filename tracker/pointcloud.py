"""Depth to points and colour-to-depth registration (camera frames in OpenCV convention, metres)."""
from __future__ import annotations

import numpy as np

from tracker.camera import Intrinsics, depth_to_points

__all__ = ["depth_to_points", "depth_to_points_open3d", "register_color_to_depth"]


def depth_to_points_open3d(depth_m: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """The same back-projection through open3d (a cross-check of ours; slower on the hot path)."""
    import open3d as o3d

    img = o3d.geometry.Image(np.ascontiguousarray(depth_m, dtype=np.float32))
    cam = o3d.camera.PinholeCameraIntrinsic(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    pc = o3d.geometry.PointCloud.create_from_depth_image(img, cam, depth_scale=1.0, depth_trunc=1e6)
    return np.asarray(pc.points)


def register_color_to_depth(depth_m: np.ndarray, depth_intr: Intrinsics, color: np.ndarray,
                            color_intr: Intrinsics, depth_to_color: np.ndarray) -> np.ndarray:
    """Colour image resampled onto the depth image's pixels (H, W, 3) uint8, black where unknown.

    Each valid depth pixel is back-projected, moved into the colour camera by the 4x4
    ``depth_to_color`` transform (metres) and looked up at its nearest colour pixel. Surfaces hidden
    from the colour camera are not detected (the Kinect's cameras are 2.5 cm apart: a thin rim).
    """
    H, W = depth_m.shape
    out = np.zeros((H, W, 3), dtype=np.uint8)
    valid = np.isfinite(depth_m) & (depth_m > 0)
    vs, us = np.nonzero(valid)
    z = depth_m[vs, us].astype(np.float64)
    P = np.stack([(us - depth_intr.cx) / depth_intr.fx * z, (vs - depth_intr.cy) / depth_intr.fy * z, z], 1)
    T = np.asarray(depth_to_color, dtype=float)
    Pc = P @ T[:3, :3].T + T[:3, 3]
    front = Pc[:, 2] > 1e-6
    uc = np.full(len(Pc), -1)
    vc = np.full(len(Pc), -1)
    uc[front] = np.rint(color_intr.fx * Pc[front, 0] / Pc[front, 2] + color_intr.cx).astype(int)
    vc[front] = np.rint(color_intr.fy * Pc[front, 1] / Pc[front, 2] + color_intr.cy).astype(int)
    ch, cw = color.shape[:2]
    ok = front & (uc >= 0) & (uc < cw) & (vc >= 0) & (vc < ch)
    out[vs[ok], us[ok]] = color[vc[ok], uc[ok]]
    return out
