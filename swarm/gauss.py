"""Batched Gaussian helpers for small (2x2, 3x3) covariances, vectorised over leading axes."""
from __future__ import annotations

import numpy as np

EPS = np.finfo(float).eps


def inv2(S: np.ndarray) -> np.ndarray:
    """Inverse of 2x2 matrices S (..., 2, 2) in closed form."""
    a, b, c, d = S[..., 0, 0], S[..., 0, 1], S[..., 1, 0], S[..., 1, 1]
    det = a * d - b * c
    out = np.empty_like(S)
    out[..., 0, 0] = d / det
    out[..., 0, 1] = -b / det
    out[..., 1, 0] = -c / det
    out[..., 1, 1] = a / det
    return out


def logdet2(S: np.ndarray) -> np.ndarray:
    """log det of 2x2 matrices S (..., 2, 2)."""
    return np.log(S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0])


def log_gauss2(v: np.ndarray, S: np.ndarray) -> np.ndarray:
    """log N(v; 0, S) for 2-vectors v (..., 2) and covariances S (..., 2, 2)."""
    Si = inv2(S)
    m = np.einsum("...i,...ij,...j->...", v, Si, v)
    return -0.5 * m - 0.5 * logdet2(S) - np.log(2.0 * np.pi)


def chol(P: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of symmetric PSD matrices P (..., d, d).

    Matrices that are not numerically positive definite (FastSLAM's pose covariance
    is nearly singular right after a sample) fall back to an eigen square root with
    eigenvalues clipped at ``EPS * trace``; the result L satisfies L L^T ~= P.
    """
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    try:
        return np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        lam, U = np.linalg.eigh(P)
        floor = EPS * np.maximum(np.trace(P, axis1=-2, axis2=-1), EPS)[..., None]
        return U * np.sqrt(np.maximum(lam, floor))[..., None, :]


def log_gauss(v: np.ndarray, P: np.ndarray) -> np.ndarray:
    """log N(v; 0, P) for v (N, d) and P (N, d, d) via a square-root factor (Bailey's gauss_evaluate)."""
    L = chol(P)
    y = np.linalg.solve(L, v[..., None])[..., 0]
    logdet = 2.0 * np.linalg.slogdet(L)[1]
    d = v.shape[-1]
    return -0.5 * np.einsum("...i,...i->...", y, y) - 0.5 * logdet - 0.5 * d * np.log(2.0 * np.pi)
