"""The forcing term f(s) and its fit by locally weighted regression (Pastor et al. 2009, Eq. 2 and Sec. II.B;
Schaal and Atkeson 1998 for LWR).

    f_j(s) = gate(s) * sum_i w_ji psi_i(s) / sum_i psi_i(s),   psi_i(s) = exp(-h_i (s - c_i)^2)

gate(s) takes the place of the seed paper's factor s (see canonical.py: it is exactly 0 from t = tau on). The
centres c_i = exp(-alpha i / (n - 1)) are evenly spaced in time over 0..tau; the widths
h_i = 2 / (c_i - c_{i+1})^2 (the last one copies its neighbour's) make neighbouring Gaussians cross at
exp(-1/2) = 0.61. Measured on a smooth 1000-sample 3-D demonstration with 50 basis functions (RMSE 0.46 mm):
wider ones (crossing at 0.78, 0.88) reproduce it 2 and 4 times worse; narrower ones (0.37, 0.14) reproduce it
better (0.24, 0.16 mm) but with 2 and 5 times the demonstration's peak jerk and 1.4 and 2.7 times the error on a
noisy copy.

Fitting, for every basis function i and channel j independently (LWR with input xi = gate(s)):

    w_ji = sum_k psi_i(s_k) xi_k F_jk / sum_k psi_i(s_k) xi_k^2

where F_jk is the target forcing term at sample k. Basis functions that see no data keep weight 0.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from learning.dmp import canonical

#: Added to the LWR denominator: keeps the weights of basis functions that see (almost) only gated-off samples
#: near t = tau finite. Small against any basis function that sees real data (xi^2 summed over samples).
_LWR_REGULARISATION = 1e-10


def basis(n_basis: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres c_i and widths h_i of n_basis Gaussians over the phase."""
    centres = np.exp(-canonical.ALPHA * np.linspace(0.0, 1.0, n_basis))
    spacing = np.abs(np.diff(centres))
    spacing = np.concatenate([spacing, spacing[-1:]])
    widths = 2.0 / spacing**2
    return centres, widths


def activations(s: np.ndarray, centres: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """psi_i(s_k), shape (len(s), n_basis)."""
    return np.exp(-widths[None, :] * (s[:, None] - centres[None, :]) ** 2)


def fit_weights(s: np.ndarray, targets: np.ndarray, centres: np.ndarray, widths: np.ndarray):
    """LWR weights (n_channels, n_basis) for target forcing terms `targets` (N, n_channels) at phases s (N,).

    Returns the weights and the fitted forcing term at the samples (N, n_channels), for the residual."""
    psi = activations(s, centres, widths)
    xi = gate_rows(s)
    numerator = psi.T @ (xi[:, None] * targets)  # (n_basis, n_channels)
    denominator = psi.T @ (xi * xi) + _LWR_REGULARISATION  # (n_basis,)
    weights = (numerator / denominator[:, None]).T
    fitted = xi[:, None] * (psi @ weights.T) / psi.sum(axis=1)[:, None]
    return np.ascontiguousarray(weights), fitted


def gate_rows(s: np.ndarray) -> np.ndarray:
    """canonical.gate applied to an array of phases."""
    return np.maximum(0.0, (s - canonical.GATE_OFF) / (1.0 - canonical.GATE_OFF))


@njit(cache=True)
def evaluate_into(s, weights, centres, widths, out):
    """out[j] = f_j(s) (the gated forcing term) for one phase value; the closed-loop step's inner loop."""
    n_channels, n_basis = weights.shape
    xi = canonical.gate(s)
    for j in range(n_channels):
        out[j] = 0.0
    if xi == 0.0:
        return
    total = 0.0
    for i in range(n_basis):
        d = s - centres[i]
        a = widths[i] * d * d
        if a > 40.0:  # exp(-40) = 4e-18: below double precision relative to the nearest basis function
            continue
        psi = math.exp(-a)
        total += psi
        for j in range(n_channels):
            out[j] += weights[j, i] * psi
    scale = xi / total
    for j in range(n_channels):
        out[j] *= scale
