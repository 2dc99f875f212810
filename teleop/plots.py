"""PNG figures for people: tracking error over time, keypoint overlays."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _save(fig, path: str | Path, dpi: int = 110) -> Path:
    """Lay out, write and close a figure."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_eval(records, frames_states: dict, path: str | Path, title: str = "") -> Path:
    """Error over time (mean keypoint and fingertip error, status) and a keypoint overlay on the
    frame of median error (ground truth white, estimate red)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tracker.model.hand_model import FINGERTIP_KEYPOINTS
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
    return _save(fig, path)


def plot_synergies(basis, postures, prefix: str | Path) -> list[Path]:
    """Three PNGs after the paper's figures: eigenvalues and cumulative explained variance
    (Fig. 4/5), reconstruction error against the number of PCs (Fig. 7), and the motion of the
    first two PCs drawn on the hand (Fig. 6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tracker.model.hand_model import HandModel, N_POSE
    from tracker.preview import _BONES

    prefix = Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    out = []
    ratio = basis.explained_variance_ratio
    k = np.arange(1, len(ratio) + 1)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.bar(k, ratio * 100, color="tab:blue", alpha=0.7, label="explained variance per PC")
    ax.plot(k, np.cumsum(ratio) * 100, "o-", color="tab:red", label="cumulative")
    ax.axvline(basis.pcs + 0.5, color="gray", ls="--", lw=1)
    ax.set_xlabel("principal component")
    ax.set_ylabel("% of variance")
    ax.set_title(f"synergies of {basis.provenance.get('data', '?')} ({basis.provenance.get('samples', '?')} postures)", fontsize=9)
    ax.legend()
    ax.grid(alpha=0.3)
    out.append(_save(fig, prefix.with_name(prefix.name + "_variance.png")))

    errs = [np.degrees(basis.reconstruction_error(postures, l)) for l in k]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(k, [e.mean() for e in errs], "o-", label="mean")
    ax.plot(k, [np.percentile(e, 95) for e in errs], "s--", label="95th percentile")
    ax.set_xlabel("number of PCs l")
    ax.set_ylabel("RMS joint-angle error [deg]")
    ax.set_title("reconstruction error of a posture from l PCs", fontsize=9)
    ax.legend()
    ax.grid(alpha=0.3)
    out.append(_save(fig, prefix.with_name(prefix.name + "_reconstruction.png")))

    model = HandModel()
    fig, axes = plt.subplots(2, 5, figsize=(14, 6))
    for row, pc in enumerate((0, 1)):
        sd = np.sqrt(basis.eigenvalues[pc])
        for col, s in enumerate((-2, -1, 0, 1, 2)):
            th = np.zeros(28)
            th[N_POSE:] = basis.mean + s * sd * basis.vectors[:, pc]
            kp = model.keypoints(model.clamp(th))
            ax = axes[row, col]
            for a, b in _BONES:
                ax.plot([kp[a, 0], kp[b, 0]], [kp[a, 2], kp[b, 2]], "-", color="tab:blue", lw=1.5)
                ax.plot([kp[a, 0], kp[b, 0]], [kp[a, 1] - 0.25, kp[b, 1] - 0.25], "-", color="tab:orange", lw=1.5)
            ax.set_aspect("equal")
            ax.set_xlim(-0.02, 0.22)
            ax.set_ylim(-0.33, 0.06)
            ax.axis("off")
            ax.set_title(f"PC{pc + 1} {s:+d}σ", fontsize=9)
    fig.suptitle("first two synergies on the hand (blue: side view, orange: palm view)", fontsize=10)
    out.append(_save(fig, prefix.with_name(prefix.name + "_pcs.png"), dpi=100))
    return out


def plot_latency(runs: dict[str, list], recorded: list, path: str | Path) -> Path:
    """End-to-end latency (frame available → command received by the robot bridge): a histogram
    per replayed mode beside the live-recorded samples, and each mode's latency over the session."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.2))
    every = [np.asarray(v) for v in runs.values() if len(v)] + ([np.asarray(recorded)] if len(recorded) else [])
    hi = max(float(np.percentile(v, 99.5)) for v in every) * 1.1 if every else 1.0
    bins = np.linspace(0, hi, 60)
    for mode, v in runs.items():
        if len(v):
            ax1.hist(np.clip(v, 0, hi), bins=bins, alpha=0.55, label=f"{mode} (p50 {np.median(v):.1f} ms)")
            ax2.plot(np.arange(len(v)), v, lw=0.8, label=mode)
    if len(recorded):
        ax1.hist(np.clip(recorded, 0, hi), bins=bins, histtype="step", color="k", lw=1.4,
                 label=f"recorded live (status samples, p50 {np.median(recorded):.1f} ms)")
    ax1.set_xlabel("end-to-end latency, ms")
    ax1.set_ylabel("commands")
    ax1.legend(fontsize=8)
    ax1.set_title("latency distribution (replayed vs recorded live)")
    ax2.set_xlabel("command")
    ax2.set_ylabel("ms")
    ax2.set_title("latency over the replay")
    ax2.legend(fontsize=8)
    return _save(fig, path)
