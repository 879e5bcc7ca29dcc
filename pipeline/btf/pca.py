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

GRAM_MAX = 1024  # truncated_svd's exact Gram path up to this side: 4096 texels x 22801 configurations cost 0.77 TFLOP per channel that way, 0.11 randomized
EXACT_MAX = 1 << 24  # fit_pca: LAPACK's full SVD up to this many matrix entries (134 MB as float64; the thesis protocol's 1191 x 3 x 1024: 3.7 M), truncated_svd above (a 1024-texel crop of 18241 configurations, 56 M: LAPACK took 84 s and 2 GB)
CHUNK = 1 << 22  # entries per block of the blockwise products (16 MB of float32)


@dataclass
class PCAModel:
    basis: np.ndarray  # (k, P, 3) rows of V^T, per configuration and channel
    coeffs: np.ndarray  # (T, k) U Sigma
    singular_values: np.ndarray  # (min(T, 3P),)

    @property
    def k(self) -> int:
        return self.basis.shape[0]

    def reconstruct(self, texels=None, configs=None) -> np.ndarray:
        """(P, T, 3) preprocessed values at the sampled configurations (``configs``: an index or
        slice of them, the rows of a block)."""
        c = self.coeffs if texels is None else self.coeffs[texels]
        b = self.basis if configs is None else self.basis[:, configs]
        return np.einsum("tk,kpc->ptc", c, b, optimize=True).astype(np.float32)

    def at(self, weights, texels=None) -> np.ndarray:
        """(Q, T, 3) at new configurations from an angular-interpolation weight matrix (Q, P)
        (pipeline.btf.interpolate.pair_weights): PCA decode + interpolation of its basis, which
        equals interpolating the decoded textures because both are linear."""
        b = np.stack([weights @ self.basis[i].astype(np.float64) for i in range(self.k)])  # (k, Q, 3)
        c = self.coeffs if texels is None else self.coeffs[texels]
        return np.einsum("tk,kqc->qtc", c, b, optimize=True).astype(np.float32)


def fit_pca(y, k: int) -> PCAModel:
    """Rank-k PCA of preprocessed values y (P, T, 3). Up to EXACT_MAX matrix entries LAPACK's full
    SVD (float64; ``singular_values`` all min(T, 3P) of them); above, ``truncated_svd`` of the
    float32 matrix, the Gram matrix of its texels (``singular_values`` then the k kept,
    components beyond the numerical rank zero)."""
    P, T, C = y.shape
    if not 1 <= k <= min(T, 3 * P):
        raise RigTwinError(f"PCA rank {k} outside 1..{min(T, 3 * P)} for {T} texels and {P} configurations")
    if T * P * C <= EXACT_MAX:
        A = np.transpose(y, (1, 0, 2)).reshape(T, P * C).astype(np.float64)
        U, S, Vt = np.linalg.svd(A, full_matrices=False)
        return PCAModel(Vt[:k].reshape(k, P, C).astype(np.float32), (U[:, :k] * S[:k]).astype(np.float32), S)
    A = np.ascontiguousarray(np.transpose(y, (1, 0, 2)), np.float32).reshape(T, P * C)
    U, S, V = truncated_svd(A, k)
    basis = np.zeros((k, P * C), np.float32)
    coeffs = np.zeros((T, k), np.float32)
    basis[:len(S)], coeffs[:, :len(S)] = V.T, U * S
    return PCAModel(basis.reshape(k, P, C), coeffs, np.pad(S, (0, k - len(S))))


def project_pca(model: PCAModel, y) -> np.ndarray:
    """Coefficients (T, k) of new texels y (P, T, 3) on a fitted basis (least squares; V is
    orthonormal so this is a projection), by blocks of texels (no transposed copy of y)."""
    P, T, C = y.shape
    basis = model.basis.reshape(model.k, -1).T
    step = max(1, CHUNK // (P * C))
    return np.concatenate([np.transpose(y[:, t0:t0 + step], (1, 0, 2)).reshape(-1, P * C) @ basis
                           for t0 in range(0, T, step)]).astype(np.float32) if T else np.zeros((0, model.k), np.float32)


def truncated_svd(B, k, seed=0, gram_max: int = GRAM_MAX):
    """Rank-k SVD (U (P, k), s (k,), V (T, k)) of B (P, T) float32: the Gram matrix of the
    smaller side when it is at most ``gram_max`` (k cut to the numerical rank), else a randomized
    range finder (k + 16 columns, two power iterations; Halko et al. 2011)."""
    P, T = B.shape
    k = max(1, min(k, P, T))
    if min(P, T) <= gram_max:
        if P <= T:
            G = np.zeros((P, P))
            for t0 in range(0, T, 16384):
                b = B[:, t0:t0 + 16384].astype(np.float64)
                G += b @ b.T
            w, U = np.linalg.eigh(G)
            o = np.argsort(w)[::-1][:k]
            s = np.sqrt(np.clip(w[o], 0, None))
            U = U[:, o]
            V = np.concatenate([B[:, t0:t0 + 16384].T.astype(np.float64) @ U for t0 in range(0, T, 16384)]) / np.maximum(s, 1e-30)
        else:
            G = np.zeros((T, T))
            for p0 in range(0, P, 4096):
                b = B[p0:p0 + 4096].astype(np.float64)
                G += b.T @ b
            w, V = np.linalg.eigh(G)
            o = np.argsort(w)[::-1][:k]
            s = np.sqrt(np.clip(w[o], 0, None))
            V = V[:, o]
            U = np.concatenate([B[p0:p0 + 4096].astype(np.float64) @ V for p0 in range(0, P, 4096)]) / np.maximum(s, 1e-30)
        keep = max(1, int(np.sum(s > s[0] * 1e-6)))  # components beyond the numerical rank carry noise only
        return U[:, :keep], s[:keep], V[:, :keep]
    rng = np.random.default_rng([seed, 36])
    Y = B @ rng.standard_normal((T, k + 16)).astype(np.float32)
    for _ in range(2):
        Q = np.linalg.qr(Y)[0].astype(np.float32)
        Z = np.linalg.qr(B.T @ Q)[0].astype(np.float32)
        Y = B @ Z
    Q = np.linalg.qr(Y.astype(np.float64))[0]
    ub, s, vt = np.linalg.svd((Q.T.astype(np.float32) @ B).astype(np.float64), full_matrices=False)
    return (Q @ ub)[:, :k], s[:k], vt[:k].T


def pca_sizes(k: int, n_angles: int, n_texels: int) -> dict:
    """Table 4.1 accounting (coefficients): decoder = V (k x 3n), maps = k per texel, input =
    3 n per texel; the whitening's mean and std (2 per texel) are listed apart, as the thesis's
    totals leave them out."""
    dec, maps, inp = k * 3 * n_angles, k * n_texels, 3 * n_angles * n_texels
    return {"decoder": dec, "maps": maps, "whitening": 2 * n_texels, "total": dec + maps, "input": inp,
            "compression_ratio": inp / (dec + maps)}
