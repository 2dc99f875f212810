"""Benchmark: two versions of the tracker timed in lock step, so that a machine whose speed drifts
(a shared VM: this project's ran the same search at 28 ms one hour and 59 ms the next) times both
alike. Each version runs in its own process (they cannot share one: both are the package
``tracker``); the parent hands them the same held-out frames one at a time, in turn, the order
swapped every frame. Figures per version: the initialisation's search (``HandState.ms["init"]``),
the segmentation and the whole cold frame, each frame's best of ``--repeats`` from a reset tracker;
and the tracked step over whole sequences (each version's own tracker, the same frames in turn).

Run: .venv/bin/python benchmarks/paired_speed.py [--base REV_OR_FOLDER] [--suites motion,gestures]
Prints one JSON object per line (``bench: tracking.paired_speed``); progress on stderr.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import tracker  # noqa: F401  - first: its BLAS set-up
import numpy as np

from tracker.paths import REPO_ROOT, shared_dir

# One worker per version: reads "search I" / "track I" lines, answers one JSON line each.
WORKER = r'''
import json, os, sys, time
sys.path.insert(0, os.environ["TRACKER_ROOT"])
import tracker
import numpy as np
from tracker.fit.tracker import HandTracker
from tracker.sim.heldout import HeldoutSource

suite, split = os.environ["SUITE"], os.environ["SPLIT"]
n, seqs, repeats = int(os.environ["FRAMES"]), int(os.environ["SEQUENCES"]), int(os.environ["REPEATS"])
cold = []
for fr in HeldoutSource(suite=suite, split=split, sequences=20, seed=0):
    if fr.groundtruth is not None and fr.groundtruth.visible and fr.meta["sequence_frame"] % 7 == 3:
        cold.append(fr)
    if len(cold) >= n:
        break
seq_frames = list(HeldoutSource(suite=suite, split=split, sequences=seqs, seed=0)) if seqs else []
tr = HandTracker()
for fr in cold[:3]:  # compiled kernels loaded before the first timed frame
    tr.reset()
    tr.step(fr)
print(json.dumps({"cold": len(cold), "track": len(seq_frames)}), flush=True)
seq_tracker, current = None, object()
for line in sys.stdin:
    what, i = line.split()
    i = int(i)
    if what == "search":
        best = {"init": np.inf, "segment": np.inf, "total": np.inf}
        for _ in range(repeats):
            tr.reset()
            t = time.perf_counter()
            st = tr.step(cold[i])
            got = {"init": st.ms.get("init", np.inf), "segment": st.ms.get("segment", np.inf),
                   "total": (time.perf_counter() - t) * 1000}
            best = {k: min(best[k], got[k]) for k in best}
        print(json.dumps({k: (v if np.isfinite(v) else None) for k, v in best.items()}), flush=True)
    else:
        fr = seq_frames[i]
        if fr.meta["sequence"] != current:
            seq_tracker, current = HandTracker(), fr.meta["sequence"]
        t = time.perf_counter()
        st = seq_tracker.step(fr)
        print(json.dumps({"status": st.status, "ms": (time.perf_counter() - t) * 1000}), flush=True)
'''


def _checkout(rev_or_dir: str, tmp: Path) -> Path:
    """A folder holding the version: ``rev_or_dir`` itself when it is one, else that git revision
    of this repository, extracted into ``tmp``."""
    p = Path(rev_or_dir)
    if (p / "tracker" / "__init__.py").is_file():
        return p.resolve()
    try:
        data = subprocess.run(["git", "-C", str(REPO_ROOT), "archive", "--format=tar", rev_or_dir],
                              capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        detail = e.stderr.decode(errors="replace").strip() if isinstance(e, subprocess.CalledProcessError) else e
        raise SystemExit(f"paired_speed: {rev_or_dir!r} is neither a checkout folder nor a git revision ({detail})")
    out = tmp / rev_or_dir.replace("/", "_")
    with tarfile.open(fileobj=io.BytesIO(data)) as t:
        t.extractall(out, filter="data")
    return out


class _Worker:
    def __init__(self, root: Path, env: dict) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", WORKER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, env={**env, "TRACKER_ROOT": str(root)})
        first = self.proc.stdout.readline()
        if not first:
            raise SystemExit(f"paired_speed: the worker for {root} did not start (see its error above)")
        self.sizes = json.loads(first)

    def ask(self, what: str, i: int) -> dict:
        self.proc.stdin.write(f"{what} {i}\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def _median(rows: list[dict], key: str) -> float | None:
    v = [r[key] for r in rows if r.get(key) is not None]
    return round(float(np.median(v)), 3) if v else None


def run_suite(roots: dict, suite: str, split: str, frames: int, sequences: int, repeats: int) -> list[dict]:
    env = {**os.environ, "SUITE": suite, "SPLIT": split, "FRAMES": str(frames), "SEQUENCES": str(sequences),
           "REPEATS": str(repeats), "TELEOP_SHARED_DIR": str(shared_dir())}
    workers = {name: _Worker(root, env) for name, root in roots.items()}
    names = list(workers)
    out = []
    try:
        n = min(w.sizes["cold"] for w in workers.values())
        rows: dict = {k: [] for k in names}
        for i in range(n):
            for k in (names if i % 2 == 0 else names[::-1]):
                rows[k].append(workers[k].ask("search", i))
            print(f"# {suite}: cold frame {i + 1}/{n}", file=sys.stderr, flush=True)
        ratio = [b["init"] / a["init"] for a, b in zip(rows[names[0]], rows[names[1]]) if a["init"] and b["init"]]
        out.append({"bench": "tracking.paired_speed", "what": "cold_frame", "suite": suite, "split": split,
                    "frames": n, "repeats": repeats, "versions": {k: str(roots[k]) for k in names},
                    "search_ms_median": {k: _median(rows[k], "init") for k in names},
                    "segment_ms_median": {k: _median(rows[k], "segment") for k in names},
                    "cold_frame_ms_median": {k: _median(rows[k], "total") for k in names},
                    f"search_{names[1]}_over_{names[0]}_per_frame": round(float(np.median(ratio)), 3) if ratio else None})
        m = min(w.sizes["track"] for w in workers.values())
        if m:
            rows = {k: [] for k in names}
            for i in range(m):
                for k in (names if i % 2 == 0 else names[::-1]):
                    rows[k].append(workers[k].ask("track", i))
            tracked = {k: [r["ms"] for r in rows[k] if r["status"] == "tracking"] for k in names}
            same = sum(a["status"] == b["status"] for a, b in zip(rows[names[0]], rows[names[1]]))
            out.append({"bench": "tracking.paired_speed", "what": "tracked_step", "suite": suite, "split": split,
                        "sequences": sequences, "frames": m, "frames_with_the_same_status": same,
                        "ms_per_tracked_frame_median": {k: round(float(np.median(v)), 3) if v else None
                                                        for k, v in tracked.items()}})
    finally:
        for w in workers.values():
            w.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="HEAD~1", help="the version to compare with: a git revision of this "
                    "repository or a checkout folder (default HEAD~1)")
    ap.add_argument("--other", default=str(REPO_ROOT), help="the other version (default: this checkout)")
    ap.add_argument("--suites", default="motion,gestures,scenes", help="held-out suites, comma-separated")
    ap.add_argument("--split", default="test", choices=("dev", "test"))
    ap.add_argument("--frames", type=int, default=40, help="cold frames a suite (default 40)")
    ap.add_argument("--sequences", type=int, default=4, help="whole sequences for the tracked step (0: none)")
    ap.add_argument("--repeats", type=int, default=3, help="each cold frame's best of this many (default 3)")
    args = ap.parse_args()
    if args.frames < 1 or args.repeats < 1 or args.sequences < 0:
        ap.error("--frames and --repeats must be at least 1, --sequences at least 0")
    with tempfile.TemporaryDirectory() as tmp:
        roots = {"base": _checkout(args.base, Path(tmp)), "this": _checkout(args.other, Path(tmp))}
        for suite in [s for s in args.suites.split(",") if s]:
            for line in run_suite(roots, suite, args.split, args.frames, args.sequences, args.repeats):
                print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
