"""Discrete linear-quadratic design helpers (scipy's Riccati solver and ZOH discretization)."""

from __future__ import annotations

import numpy as np
from scipy import linalg, signal


def zoh(A: np.ndarray, B: np.ndarray, sample_time_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization of dx/dt = A x + B u (scipy.signal.cont2discrete)."""
    n, m = B.shape
    Ad, Bd, *_ = signal.cont2discrete((A, B, np.eye(n), np.zeros((n, m))), sample_time_s, "zoh")
    return Ad, Bd


def dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gain K and Riccati solution P of the infinite-horizon discrete LQR.

    Minimizes Σ xᵀQx + uᵀRu subject to x⁺ = A x + B u with u = −K x,
    K = (R + BᵀPB)⁻¹ BᵀPA. Raises ValueError if the closed loop is not stable.
    """
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    P = linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    radius = max(abs(np.linalg.eigvals(A - B @ K)))
    if not radius < 1.0:
        raise ValueError(f"LQR closed loop is not stable (spectral radius {radius:.6f})")
    return K, P


def kalman_gain(A: np.ndarray, C: np.ndarray, process_cov: np.ndarray, measurement_cov: np.ndarray) -> np.ndarray:
    """Steady-state gain M of the current-estimate Kalman filter x̂ = x̄ + M (y − C x̄).

    Dual Riccati equation (scipy), for the a-priori covariance P: M = P Cᵀ (C P Cᵀ + V)⁻¹.
    """
    W = np.atleast_2d(np.asarray(process_cov, dtype=float))
    V = np.atleast_2d(np.asarray(measurement_cov, dtype=float))
    P = linalg.solve_discrete_are(A.T, C.T, W, V)
    return P @ C.T @ np.linalg.inv(C @ P @ C.T + V)
