"""Damped least squares (paper eq. 4-7) with step halving, separate from the problem's terms.

Δθ = (JᵀWJ + λ²I)⁻¹ JᵀWe, with λ small on the posture and zero on the 6 global parameters; a step
that does not lower the energy is halved (up to ``max_halvings`` times); joint limits by
projection after each step. With a ``basis`` M (28 x n) the unknowns are coefficients α of
θ = θ₀ + M α (the synergy space of paper eq. 8-11): J_α = J M, damping given in α-space.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from tracker.fit.energies import NormalEquations
from tracker.model.hand_model import N_PARAMS, N_POSE, HandModel, HandPose


@dataclass(frozen=True)
class SolverConfig:
    iterations: int = 10
    damping_posture: float = 2e-5  # λ² on the posture parameters (energy units per rad²)
    damping_pose: float = 0.0  # λ² on the global pose: none, as in the paper
    max_halvings: int = 4
    rel_tolerance: float = 1e-4  # stop when an accepted step lowers the energy by less than this fraction


class SolveResult(NamedTuple):
    theta: np.ndarray
    energy: float
    iterations: int
    halvings: int
    energies: list


class DampedLeastSquares:
    def __init__(self, model: HandModel, config: SolverConfig | None = None) -> None:
        self.model = model
        self.config = config or SolverConfig()

    def damping(self) -> np.ndarray:
        d = np.full(N_PARAMS, self.config.damping_posture)
        d[:N_POSE] = self.config.damping_pose
        return d

    def energy(self, theta: np.ndarray, terms: Sequence) -> float:
        """Σ of the terms' energies at θ (each term also linearises itself there)."""
        return self._evaluate(theta, terms)[0]

    def _evaluate(self, theta: np.ndarray, terms: Sequence) -> tuple[float, HandPose]:
        pose = self.model.forward(theta)
        return sum(t.energy(self.model, pose, theta) for t in terms), pose

    def solve(self, theta0: np.ndarray, terms: Sequence,
              basis: np.ndarray | None = None, basis_damping: np.ndarray | None = None,
              iterations: int | None = None, free: np.ndarray | None = None,
              energy0: float | None = None) -> SolveResult:
        """Minimise the sum of ``terms`` (each with ``energy`` and ``accumulate``) from θ₀.
        ``free`` (bool 28) fixes the other parameters. ``energy0``: the terms' energy at θ₀ when
        they are already linearised there (e.g. by the solve that ended at θ₀), which saves one
        evaluation."""
        cfg = self.config
        model = self.model
        theta = model.clamp(np.asarray(theta0, dtype=float))
        if energy0 is None:
            E, pose = self._evaluate(theta, terms)
        else:
            E, pose = float(energy0), model.forward(theta)
        energies = [E]
        damp = self.damping()
        halvings = 0
        it = 0
        n_iter = cfg.iterations if iterations is None else iterations
        for it in range(1, n_iter + 1):
            ne = NormalEquations(basis)  # at θ, whose pose the last evaluation left in ``pose``
            for term in terms:
                term.accumulate(model, pose, theta, ne)
            if basis is not None:
                A = ne.A
                k = np.arange(len(A))
                A[k, k] += basis_damping if basis_damping is not None else 0.0
                A[k, k] += 1e-12
                step = basis @ _solve(A, ne.b)
            else:
                A = ne.A + np.diag(damp)
                b = ne.b.copy()
                if free is not None:
                    A = A[np.ix_(free, free)]
                    b = b[free]
                d = _solve(A, b)
                step = np.zeros(N_PARAMS)
                if free is not None:
                    step[free] = d
                else:
                    step = d
            alpha = 1.0
            accepted = False
            for _ in range(cfg.max_halvings + 1):
                cand = model.clamp(theta + alpha * step)
                Ec, pose_c = self._evaluate(cand, terms)  # also moves the correspondences to cand
                if Ec < E:
                    accepted = True
                    break
                alpha *= 0.5
                halvings += 1
            if not accepted:
                self.energy(theta, terms)  # linearisation (correspondences) back at the kept θ
                break
            gain = E - Ec
            theta, E, pose = cand, Ec, pose_c
            energies.append(E)
            if gain < cfg.rel_tolerance * max(E, 1e-15):
                break
        return SolveResult(theta, E, it, halvings, energies)


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(A, b, rcond=None)[0]
