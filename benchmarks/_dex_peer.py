"""The peer for benchmarks/retarget.py: dex-retargeting's vector optimiser on the same URDFs and
human motion. Runs in its own environment (.venv-bench: torch + dex-retargeting; `make bench-env`),
never in the product's. Usage: _dex_peer.py URDF_DIR ROBOT KEYPOINTS.npy OUT.npz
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
    qs, ms = [], []
    for joint_pos in kp:
        ref = joint_pos[idx[1], :] - joint_pos[idx[0], :]
        t = time.perf_counter()
        q = retargeting.retarget(ref)
        ms.append((time.perf_counter() - t) * 1000)
        qs.append(q)
    np.savez(out, q=np.array(qs), ms=np.array(ms), joint_names=np.array(retargeting.joint_names))


if __name__ == "__main__":
    main()
