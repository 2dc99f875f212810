"""PNG figures for people: tracking error over time, keypoint overlays."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_eval(records, frames_states: dict, path: str | Path, title: str = "") -> Path:
    """Error over time (mean keypoint and fingertip error, status) and a keypoint overlay on the
    frame of median error (ground truth white, estimate red)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tracker.hand_model import FINGERTIP_KEYPOINTS
    from tracker.preview import depth_to_rgb, draw_keypoints

    idx = np.array([r.frame for r in records])
    kp = np.array([np.nan if r.keypoint_error_mm is None else r.keypoint_error_mm.mean() for r in records])
    tip = np.array([np.nan if r.keypoint_error_mm is None else r.keypoint_error_mm[list(FINGERTIP_KEYPOINTS)].mean()
                    for r in records])
    fig, axes = plt.subplots(1, 2, figsize=(14, 4.8), gridspec_kw={"width_ratios": [1.6, 1]})
    ax = axes[0]
    ax.plot(idx, kp, lw=1, label="mean keypoint error")
    ax.plot(idx, tip, lw=1, label="mean fingertip error", alpha=0.8)
    for r in records:
        if r.status != "tracking":
            ax.axvspan(r.frame - 0.5, r.frame + 0.5, color="red" if r.status == "lost" else "orange", alpha=0.25, lw=0)
    ax.set_xlabel("frame")
    ax.set_ylabel("error [mm]")
    ax.set_title(f"tracking error {title}  (red: lost, orange: init)", fontsize=9)
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    ax.set_ylim(bottom=0)
    ax = axes[1]
    cand = [k for k in frames_states if frames_states[k][1].keypoints_m is not None]
    if cand:
        errs = {r.frame: (r.keypoint_error_mm.mean() if r.keypoint_error_mm is not None else np.inf) for r in records}
        finite = [k for k in cand if np.isfinite(errs.get(k, np.inf))]
        pick = sorted(finite, key=lambda k: errs[k])[len(finite) // 2] if finite else cand[len(cand) // 2]
        fr, st = frames_states[pick]
        img = fr.color.copy() if fr.color is not None else depth_to_rgb(fr.depth)
        if fr.groundtruth is not None and fr.groundtruth.keypoints_m is not None:
            img = draw_keypoints(img, fr.groundtruth.keypoints_m, fr.intrinsics, (255, 255, 255))
        img = draw_keypoints(img, st.keypoints_m, fr.intrinsics, (255, 0, 0))
        uv = fr.intrinsics.project(st.keypoints_m)
        c = uv.mean(axis=0).astype(int)
        h = 130
        v0, u0 = max(c[1] - h, 0), max(c[0] - h, 0)
        ax.imshow(img[v0:c[1] + h, u0:c[0] + h])
        e = errs.get(pick, np.nan)
        ax.set_title(f"frame {pick}: estimate (red) vs ground truth (white), {e:.1f} mm", fontsize=9)
    ax.axis("off")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
