"""Benchmark: synergy structure of the project's grasp corpus and of the real human motion
(variance explained by the first 2, 3 and 6 PCs; paper: about 70, 80 and 90 %), and how the two
bases compare (principal angles between their 6-PC subspaces; how well each reconstructs the other).

Run: .venv/bin/python benchmarks/synergies.py. Prints one JSON object per line.
"""
from __future__ import annotations

import json

import numpy as np

from tracker.paths import shared_path
from tracker.model.posture_corpus import CORPUS_NAME, grasp_corpus
from tracker.fit.synergies import SynergyBasis, load_postures, principal_angles


def _line(name: str, b: SynergyBasis, X: np.ndarray) -> dict:
    cum = np.cumsum(b.explained_variance_ratio)
    return {"bench": "synergies.variance", "data": name, "samples": len(X),
            "explained_variance": {"2": round(float(cum[1]), 4), "3": round(float(cum[2]), 4), "6": round(float(cum[5]), 4)},
            "reconstruction_rms_deg_6pcs": round(float(np.degrees(b.reconstruction_error(X, 6)).mean()), 3)}


def main() -> None:
    C = grasp_corpus()
    bc = SynergyBasis.fit(C)
    print(json.dumps(_line(f"corpus:{CORPUS_NAME}", bc, C)))
    path = shared_path("data", "postures", "mediapipe_right_hand_621.npy")
    if not path.is_file():
        print(json.dumps({"bench": "synergies.variance", "skipped": f"not found: {path}"}))
        return
    R, info = load_postures(path)
    br = SynergyBasis.fit(R)
    print(json.dumps({**_line(path.name, br, R), "ik_rms_mm_median": info.get("ik_rms_mm_median")}))
    print(json.dumps({"bench": "synergies.compare", "a": f"corpus:{CORPUS_NAME}", "b": path.name, "pcs": 6,
                      "principal_angles_deg": [round(float(x), 2) for x in principal_angles(bc, br, 6)],
                      "corpus_basis_on_real_rms_deg": round(float(np.degrees(bc.reconstruction_error(R, 6)).mean()), 3),
                      "real_basis_on_corpus_rms_deg": round(float(np.degrees(br.reconstruction_error(C, 6)).mean()), 3)}))


if __name__ == "__main__":
    main()
