"""Matrix-normal inverse-Wishart prior of one VAR(r) behaviour: sufficient statistics, marginal likelihood,
posterior means and posterior draws (docs/segmentation.md, mathematics section 2).

Statistics are kept as raw sums of w w^T with w = [x; y] (x: the lagged vector, length d r; y: the observation,
length d), so adding or removing steps is an addition. The prior enters as the block
P0 = [[K0, K0 M^T], [M K0, M K0 M^T + S0]]; one Cholesky factor of raw + P0 = [[S_xx, S_xy], [S_yx, S_yy + S0]]
gives log|S_xx| (upper-left block) and log|S0 + S_y|x| (its Schur complement) without a subtraction that could
lose positive definiteness. All kernels are explicit loops compiled by numba (cache=True).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

LOG_PI = math.log(math.pi)


@dataclass(frozen=True)
class MNIWPrior:
    """Sigma ~ IW(nu0, S0); A | Sigma ~ MN(M, Sigma, K0^{-1}) with A in R^{d x dr} (docs/segmentation.md,
    mathematics section 1)."""

    nu0: float
    S0: np.ndarray       # (d, d), positive definite
    K0: np.ndarray       # (dr, dr) precision over A's columns
    M: np.ndarray        # (d, dr) prior mean of A

    @property
    def d(self) -> int:
        return self.S0.shape[0]

    @property
    def dr(self) -> int:
        return self.K0.shape[0]

    def block(self) -> np.ndarray:
        """P0 = [[K0, K0 M^T], [M K0, M K0 M^T + S0]], ordered as w = [x; y]."""
        K0, M, S0 = self.K0, self.M, self.S0
        top = np.hstack([K0, K0 @ M.T])
        bottom = np.hstack([M @ K0, M @ K0 @ M.T + S0])
        return np.ascontiguousarray(np.vstack([top, bottom]))

    def constants(self) -> np.ndarray:
        """[nu0, d, dr, log|S0|, log|K0|] for the kernels."""
        return np.array([self.nu0, self.d, self.dr, np.linalg.slogdet(self.S0)[1],
                         np.linalg.slogdet(self.K0)[1]], dtype=np.float64)


# ---------------------------------------------------------------------------------------------- small linear algebra
@njit(cache=True)
def cholesky_lower(A, L):
    """L L^T = A for a symmetric positive definite A (lower triangle of L written, upper zeroed).
    Returns False when A is not numerically positive definite."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            L[i, j] = 0.0
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not (s > 0.0):
            return False
        ljj = math.sqrt(s)
        L[j, j] = ljj
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / ljj
    return True


@njit(cache=True)
def multigammaln(a, d):
    """log Gamma_d(a) = d(d-1)/4 log(pi) + sum_{j=1..d} log Gamma(a + (1 - j)/2)."""
    s = d * (d - 1) / 4.0 * LOG_PI
    for j in range(d):
        s += math.lgamma(a - j / 2.0)
    return s


# ------------------------------------------------------------------------------------------------- statistics
@njit(cache=True)
def accumulate_stats(W, z, K, raw, counts):
    """raw[k] = sum_{t: z_t = k} w_t w_t^T, counts[k] = #{t: z_t = k} (both overwritten). W: (T, D)."""
    D = W.shape[1]
    for k in range(K):
        counts[k] = 0
        for a in range(D):
            for b in range(D):
                raw[k, a, b] = 0.0
    for t in range(W.shape[0]):
        k = z[t]
        counts[k] += 1
        for a in range(D):
            wa = W[t, a]
            for b in range(a + 1):
                raw[k, a, b] += wa * W[t, b]
    for k in range(K):
        for a in range(D):
            for b in range(a):
                raw[k, b, a] = raw[k, a, b]


@njit(cache=True)
def window_stats(W, start, stop, out):
    """out = sum_{t in [start, stop)} w_t w_t^T."""
    D = W.shape[1]
    for a in range(D):
        for b in range(D):
            out[a, b] = 0.0
    for t in range(start, stop):
        for a in range(D):
            wa = W[t, a]
            for b in range(a + 1):
                out[a, b] += wa * W[t, b]
    for a in range(D):
        for b in range(a):
            out[b, a] = out[a, b]


@njit(cache=True)
def _block_cholesky(raw, P0, L, B):
    D = P0.shape[0]
    for a in range(D):
        for b in range(D):
            B[a, b] = raw[a, b] + P0[a, b]
    return cholesky_lower(B, L)


@njit(cache=True)
def log_marginal(raw, n, P0, const):
    """log m(Y_k) of docs/segmentation.md, mathematics section 2 (AOAS eq. 26 corrected: log(pi), d/2 on the
    determinants, S0 + S_y|x):
    -(n d/2) log pi + log G_d((n + nu0)/2) - log G_d(nu0/2) + (nu0/2) log|S0| - ((n + nu0)/2) log|S0 + S_y|x|
    + (d/2) log|K0| - (d/2) log|S_xx|. Zero for n = 0. -inf if the block matrix is not positive definite."""
    if n == 0:
        return 0.0
    nu0 = const[0]
    d = int(const[1])
    dr = int(const[2])
    D = d + dr
    L = np.empty((D, D))
    B = np.empty((D, D))
    if not _block_cholesky(raw, P0, L, B):
        return -np.inf
    logdet_xx = 0.0
    for a in range(dr):
        logdet_xx += 2.0 * math.log(L[a, a])
    logdet_s = 0.0
    for a in range(dr, D):
        logdet_s += 2.0 * math.log(L[a, a])
    return (-(n * d / 2.0) * LOG_PI + multigammaln((n + nu0) / 2.0, d) - multigammaln(nu0 / 2.0, d)
            + (nu0 / 2.0) * const[3] - ((n + nu0) / 2.0) * logdet_s
            + (d / 2.0) * const[4] - (d / 2.0) * logdet_xx)


@njit(cache=True)
def log_marginal_all(raw, counts, P0, const, out):
    for k in range(out.shape[0]):
        out[k] = log_marginal(raw[k], counts[k], P0, const)


@njit(cache=True)
def _lower_solve_right(L21, L11, out):
    """out = L21 L11^{-1} (L11 lower triangular): solve out L11 = L21 row by row."""
    m, n = L21.shape
    for i in range(m):
        for j in range(n - 1, -1, -1):
            s = L21[i, j]
            for k in range(j + 1, n):
                s -= out[i, k] * L11[k, j]
            out[i, j] = s / L11[j, j]


@njit(cache=True)
def posterior_mean(raw, n, P0, const, A_out, Lsig_out):
    """Auxiliary means of docs/segmentation.md, mathematics section 2: A-hat = S_yx S_xx^{-1};
    Sigma-hat = (S0 + S_y|x)/(nu0 + n - d - 1), returned as its lower Cholesky factor. Returns False if the
    statistics are not positive definite."""
    nu0 = const[0]
    d = int(const[1])
    dr = int(const[2])
    D = d + dr
    L = np.empty((D, D))
    B = np.empty((D, D))
    if not _block_cholesky(raw, P0, L, B):
        return False
    _lower_solve_right(L[dr:, :dr], L[:dr, :dr], A_out)
    scale = 1.0 / math.sqrt(nu0 + n - d - 1.0)
    for a in range(d):
        for b in range(d):
            Lsig_out[a, b] = L[dr + a, dr + b] * scale if b <= a else 0.0
    return True


@njit(cache=True)
def posterior_means_all(raw, counts, P0, const, A_out, Lsig_out):
    ok = True
    for k in range(raw.shape[0]):
        ok &= posterior_mean(raw[k], counts[k], P0, const, A_out[k], Lsig_out[k])
    return ok


@njit(cache=True)
def posterior_sample(raw, n, P0, const, chi2, normB, normZ, A_out, Lsig_out):
    """One draw of theta from the MNIW posterior (docs/segmentation.md, mathematics section 2):
    Sigma ~ IW(nu0 + n, Psi), Psi = S0 + S_y|x = C C^T; by Bartlett, Sigma^{-1} = C^{-T} B B^T C^{-1} with B lower,
    B_jj = sqrt(chi2(nu0 + n - j)), B_ij ~ N(0, 1) (i > j); so R = C B^{-T} is a square root of Sigma.
    A = A-hat + R Z L11^{-1}, Z ~ N(0, I), L11 L11^T = S_xx (matrix normal with row cov Sigma, column cov S_xx^{-1}).
    chi2 (d,), normB (d, d) lower part used, normZ (d, dr): pre-drawn so that the chain's numpy Generator alone
    determines the result. Returns False if the statistics are not positive definite."""
    d = int(const[1])
    dr = int(const[2])
    D = d + dr
    L = np.empty((D, D))
    Bm = np.empty((D, D))
    if not _block_cholesky(raw, P0, L, Bm):
        return False
    C = L[dr:, dr:]
    Bt = np.zeros((d, d))
    for i in range(d):
        Bt[i, i] = math.sqrt(chi2[i])
        for j in range(i):
            Bt[i, j] = normB[i, j]
    # R = C B^{-T}: solve R B^T = C, B^T upper triangular -> columns left to right.
    R = np.empty((d, d))
    for i in range(d):
        for j in range(d):
            s = C[i, j]
            for k in range(j):
                s -= R[i, k] * Bt[j, k]
            R[i, j] = s / Bt[j, j]
    Sig = np.empty((d, d))
    for i in range(d):
        for j in range(d):
            s = 0.0
            for k in range(d):
                s += R[i, k] * R[j, k]
            Sig[i, j] = s
    if not cholesky_lower(Sig, Lsig_out):
        return False
    Ahat = np.empty((d, dr))
    _lower_solve_right(L[dr:, :dr], L[:dr, :dr], Ahat)
    RZ = np.empty((d, dr))
    for i in range(d):
        for j in range(dr):
            s = 0.0
            for k in range(d):
                s += R[i, k] * normZ[k, j]
            RZ[i, j] = s
    noise = np.empty((d, dr))
    _lower_solve_right(RZ, L[:dr, :dr], noise)
    for i in range(d):
        for j in range(dr):
            A_out[i, j] = Ahat[i, j] + noise[i, j]
    return True


@njit(cache=True)
def posterior_samples_all(raw, counts, P0, const, chi2, normB, normZ, A_out, Lsig_out):
    ok = True
    for k in range(raw.shape[0]):
        ok &= posterior_sample(raw[k], counts[k], P0, const, chi2[k], normB[k], normZ[k], A_out[k], Lsig_out[k])
    return ok


def draw_posterior(raw: np.ndarray, counts: np.ndarray, prior: MNIWPrior, rng: np.random.Generator,
                   ) -> tuple[np.ndarray, np.ndarray]:
    """theta_k for every feature k from its MNIW posterior: (A (K, d, dr), lower Cholesky of Sigma (K, d, d))."""
    K = raw.shape[0]
    d, dr = prior.d, prior.dr
    df = prior.nu0 + counts[:, None].astype(np.float64) - np.arange(d)[None, :]
    chi2 = rng.chisquare(df) if K else np.zeros((0, d))
    normB = rng.standard_normal((K, d, d))
    normZ = rng.standard_normal((K, d, dr))
    A = np.empty((K, d, dr))
    Lsig = np.empty((K, d, d))
    if not posterior_samples_all(raw, counts.astype(np.int64), prior.block(), prior.constants(), chi2, normB, normZ,
                                 A, Lsig):
        raise FloatingPointError("MNIW posterior statistics are not positive definite")
    return A, Lsig


def draw_prior(K: int, prior: MNIWPrior, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """theta from the MNIW prior itself (zero statistics): used by the prior-birth move and by the joint tests."""
    D = prior.d + prior.dr
    return draw_posterior(np.zeros((K, D, D)), np.zeros(K, dtype=np.int64), prior, rng)
