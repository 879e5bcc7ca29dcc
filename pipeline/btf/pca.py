"""PCA baseline (thesis 4.2.1): SVD of the log-whitened ABRDF matrix A (texels x 3 n), rank k.

Colour: the three channels of every configuration are columns of A, so one set of k
coefficients per texel serves all channels and the decoder V holds k x 3n values (thesis
Table 4.1: 8 x 1508 x 3 = 36 k for shantung). As in eq. 4.1, A is not centred over texels:
the per-texel whitening already removes each ABRDF's mean. Sigma is merged into the maps.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.errors import RigTwinError


@dataclass
class PCAModel:
    basis: np.ndarray  # (k, P, 3) rows of V^T, per configuration and channel
    coeffs: np.ndarray  # (T, k) U Sigma
    singular_values: np.ndarray  # (min(T, 3P),)

    @property
    def k(self) -> int:
        return self.basis.shape[0]

    def reconstruct(self, texels=None) -> np.ndarray:
        """(P, T, 3) preprocessed values at the sampled configurations."""
        c = self.coeffs if texels is None else self.coeffs[texels]
        return np.einsum("tk,kpc->ptc", c, self.basis, optimize=True).astype(np.float32)

    def at(self, weights, texels=None) -> np.ndarray:
        """(Q, T, 3) at new configurations from an angular-interpolation weight matrix (Q, P)
        (pipeline.btf.interpolate.pair_weights): PCA decode + interpolation of its basis, which
        equals interpolating the decoded textures because both are linear."""
        b = np.stack([weights @ self.basis[i].astype(np.float64) for i in range(self.k)])  # (k, Q, 3)
        c = self.coeffs if texels is None else self.coeffs[texels]
        return np.einsum("tk,kqc->qtc", c, b, optimize=True).astype(np.float32)


def fit_pca(y, k: int) -> PCAModel:
    """Rank-k PCA of preprocessed values y (P, T, 3)."""
    P, T, C = y.shape
    if not 1 <= k <= min(T, 3 * P):
        raise RigTwinError(f"PCA rank {k} outside 1..{min(T, 3 * P)} for {T} texels and {P} configurations")
    A = np.transpose(y, (1, 0, 2)).reshape(T, P * C).astype(np.float64)
    U, S, Vt = np.linalg.svd(A, full_matrices=False)
    return PCAModel(Vt[:k].reshape(k, P, C).astype(np.float32), (U[:, :k] * S[:k]).astype(np.float32), S)


def project_pca(model: PCAModel, y) -> np.ndarray:
    """Coefficients (T, k) of new texels y (P, T, 3) on a fitted basis (least squares; V is
    orthonormal so this is a projection)."""
    P, T, C = y.shape
    A = np.transpose(y, (1, 0, 2)).reshape(T, P * C)
    return (A @ model.basis.reshape(model.k, -1).T).astype(np.float32)


def pca_sizes(k: int, n_angles: int, n_texels: int) -> dict:
    """Table 4.1 accounting (coefficients): decoder = V (k x 3n), maps = k per texel, input =
    3 n per texel; the whitening's mean and std (2 per texel) are listed apart, as the thesis's
    totals leave them out."""
    dec, maps, inp = k * 3 * n_angles, k * n_texels, 3 * n_angles * n_texels
    return {"decoder": dec, "maps": maps, "whitening": 2 * n_texels, "total": dec + maps, "input": inp,
            "compression_ratio": inp / (dec + maps)}
