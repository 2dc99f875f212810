"""The peer for benchmarks/retarget.py: dex-retargeting's vector optimiser on the same URDFs and
human motion. Runs in its own environment (.venv-bench: torch + dex-retargeting; `make bench-env`),
never in the product's. Usage: _dex_peer.py URDF_DIR ROBOT KEYPOINTS.npy OUT.npz

Served in blocks, so that the benchmark can time the two retargeters alternately (the same load on
the machine for both): the lines ``START END`` on stdin retarget frames START..END-1 and answer one
line, their times in ms (space separated); an empty line or end of input ends it, writing OUT.npz
with each frame's q from its first retargeting. Without blocks on stdin (stdin a terminal), every
frame once.
"""
import sys
import time

import numpy as np
from dex_retargeting.constants import HandType, RetargetingType, RobotName, get_default_config_path
from dex_retargeting.retargeting_config import RetargetingConfig


def main() -> None:
    urdf_dir, robot, kp_path, out = sys.argv[1:5]
    RetargetingConfig.set_default_urdf_dir(urdf_dir)
    path = get_default_config_path(getattr(RobotName, robot), RetargetingType.vector, HandType.right)
    retargeting = RetargetingConfig.load_from_file(path).build()
    idx = retargeting.optimizer.target_link_human_indices
    kp = np.load(kp_path)
    qs: dict[int, np.ndarray] = {}

    def run(a: int, b: int) -> list[float]:
        ms = []
        for i in range(a, b):
            ref = kp[i][idx[1], :] - kp[i][idx[0], :]
            t = time.perf_counter()
            q = retargeting.retarget(ref)
            ms.append((time.perf_counter() - t) * 1000)
            qs.setdefault(i, q)
        return ms

    if sys.stdin.isatty():
        ms = run(0, len(kp))
    else:
        print("ready", flush=True)
        ms = []
        for line in sys.stdin:
            if not line.strip():
                break
            a, b = (int(x) for x in line.split())
            block = run(a, b)
            ms += block
            print(" ".join(f"{x:.6f}" for x in block), flush=True)
    q = np.array([qs[i] for i in sorted(qs)])
    np.savez(out, q=q, ms=np.array(ms), joint_names=np.array(retargeting.joint_names))


if __name__ == "__main__":
    main()
