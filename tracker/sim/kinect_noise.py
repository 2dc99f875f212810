"""Kinect v1 depth sensor model: 11-bit disparity, quantisation, noise, dropouts.

The Kinect v1 measures disparity d (11-bit integer, 2047 = no data) and depth follows
z = 1 / (a·d + b) (Burrus' calibration, a < 0; ``tracker.sources.kinect_disparity``). So one
disparity step is a depth step of dz ≈ |a|·z² (1.1 mm at 0.6 m, 4.4 mm at 1.2 m), and Gaussian noise
of σ_d disparity units before rounding gives a depth spread of about |a|·z²·sqrt(σ_d² + 1/12): noise
grows with z². Depth is missing where the projector's pattern does not reach (its shadow at depth
edges, the projector sitting ``baseline`` metres to the right of the IR camera), at grazing angles,
and outside the range [min_range, max_range].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from tracker.sources.kinect_disparity import RAW_INVALID, DisparityModel

__all__ = ["RAW_INVALID", "KinectNoiseModel", "gaussian_texture", "pixel_light", "to_byte"]


_TEXTURE_SHAPE = (1031, 1283)  # primes larger than the image: random offsets decorrelate frames
_TEXTURE: list = []


def gaussian_texture() -> np.ndarray:
    """A fixed field of standard-normal samples; each frame reads it at a random offset (cheap noise)."""
    if not _TEXTURE:
        _TEXTURE.append(np.random.default_rng(20240611).standard_normal(_TEXTURE_SHAPE))
    return _TEXTURE[0]


# Colour-shading pieces shared by the renderers (generic pixel code, nothing about the hand). Note
# that numba's cache does not notice edits of these inlined helpers in the callers' cached kernels:
# clear the __pycache__ numba files after changing them.
@njit(cache=True, nogil=True, inline="always")
def pixel_light(label, cosv, out, v, u, ambient, gain):
    """Lambert shading of pixel (v, u) from a light at the camera: ``ambient + gain * cos`` (the
    cosine clamped to [0, 1]); a pixel without a surface (label < 0) is set to black in ``out``
    and gets -1."""
    if label[v, u] < 0:
        out[v, u, 0] = 0
        out[v, u, 1] = 0
        out[v, u, 2] = 0
        return -1.0
    c = cosv[v, u]
    return ambient + gain * (0.0 if c < 0.0 else (1.0 if c > 1.0 else c))


@njit(cache=True, nogil=True, inline="always")
def to_byte(x):
    """``x`` clamped to [0, 255] and truncated to an int."""
    return int(0.0 if x < 0.0 else (255.0 if x > 255.0 else x))


@njit(cache=True, nogil=True)
def _measure(z, valid, a, b, sigma, tex, oy, ox, raw):
    H, W = z.shape
    TH, TW = tex.shape
    for v in range(H):
        for u in range(W):
            if not valid[v, u]:
                raw[v, u] = RAW_INVALID
                continue
            d = (1.0 / z[v, u] - b) / a
            if sigma > 0:
                d += sigma * tex[(v + oy) % TH, (u + ox) % TW]
            r = np.rint(d)
            raw[v, u] = int(min(max(r, 0.0), RAW_INVALID - 1))


@njit(cache=True, nogil=True)
def _shadow(z, zp, fx, fy, cx, cy, baseline, tol, out):
    H, W = z.shape
    for v in range(H):
        for u in range(W):
            zz = z[v, u]
            if not np.isfinite(zz):
                continue
            x = (u - cx) / fx * zz - baseline
            y = (v - cy) / fy * zz
            up = int(np.rint(fx * x / zz + cx))
            vp = int(np.rint(fy * y / zz + cy))
            if 0 <= up < W and 0 <= vp < H and zp[vp, up] < zz - tol:
                out[v, u] = True


@dataclass(frozen=True)
class KinectNoiseModel(DisparityModel):
    """The sensor's measurement of a rendered scene: the disparity model plus noise and dropouts."""

    sigma_disparity: float = 0.5  # disparity units, before rounding to the 11-bit integer
    baseline: float = 0.075  # metres, IR projector to the right (+x) of the IR camera
    min_range: float = 0.45  # metres
    max_range: float = 4.0  # metres
    grazing_cos: float = 0.2  # |cos(normal, ray)| below this: no return (about 78 deg)
    shadow_tolerance: float = 0.01  # metres: a projector ray hitting this much nearer casts a shadow
    enabled: bool = True

    def expected_std(self, z: float) -> float:
        """Standard deviation (metres) of the depth measured on a fronto-parallel plane at z."""
        return abs(self.a) * z * z * np.sqrt(self.sigma_disparity ** 2 + 1.0 / 12.0)

    def measure_raw(self, z_true: np.ndarray, valid: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Raw 11-bit disparity (uint16, 2047 = no data) measured for true depths z_true."""
        raw = np.empty(z_true.shape, dtype=np.uint16)
        sigma = self.sigma_disparity if self.enabled else 0.0
        tex = gaussian_texture()
        oy, ox = (int(rng.integers(0, n)) for n in tex.shape)
        _measure(np.ascontiguousarray(z_true, dtype=np.float64), np.ascontiguousarray(valid), self.a, self.b,
                 float(sigma), tex, oy, ox, raw)
        return raw

    def projector_shadow(self, z_cam: np.ndarray, z_projector: np.ndarray, intr) -> np.ndarray:
        """Pixels of the camera image that the projector (rendered depth ``z_projector`` from its
        own position, same intrinsics) cannot light: they lie behind a nearer surface."""
        out = np.zeros(z_cam.shape, dtype=bool)
        _shadow(np.ascontiguousarray(z_cam, dtype=np.float64), np.ascontiguousarray(z_projector, dtype=np.float64),
                float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy), self.baseline,
                self.shadow_tolerance, out)
        return out

    def valid_mask(self, z_true: np.ndarray, cos_view: np.ndarray, shadow: np.ndarray | None) -> np.ndarray:
        """Pixels where the sensor returns depth at all (before noise)."""
        ok = np.isfinite(z_true) & (z_true >= self.min_range) & (z_true <= self.max_range)
        if self.enabled:
            ok &= cos_view >= self.grazing_cos
            if shadow is not None:
                ok &= ~shadow
        return ok
