"""The forcing term f(s) and its fit by least squares (Pastor et al. 2009, Eq. 2; the regression as in
Ijspeert et al. 2013, Neural Computation 25(2), Sec. 2.1.5, and movement_primitives).

    f_j(s) = gate(s) * sum_i w_ji psi_i(s) / sum_i psi_i(s),   psi_i(s) = exp(-h_i (s - c_i)^2)

gate(s) takes the place of the seed paper's factor s (see canonical.py: it is exactly 0 from t = tau on). The
centres c_i = exp(-alpha i / (n - 1)) are evenly spaced in time over 0..tau; the widths
h_i = WIDTH_FACTOR / (c_i - c_{i+1})^2 (the last one copies its neighbour's).

Fitting: all weights of a channel at once, the least-squares solution of X w_j = F_j over the samples k, with
X_ki = gate(s_k) psi_i(s_k) / sum_l psi_l(s_k) (the forcing term is linear in its weights) and F_jk the target
forcing term. Format version 1 fitted each weight alone by locally weighted regression (Schaal and Atkeson
1998), which treats overlapping neighbours as if they were not there: the learned forcing term was a blurred
copy of the target, short of every sharp turn, and the state at tau off the goal. Measured on bench_dmp.py's
sharp-turn shapes (W, Z, N, zigzag, 28 demonstrations, 50 basis functions), mean RMSE and the largest miss of the
goal at tau: LWR 0.32 mm and 0.022 mm; least squares on LWR's widths (neighbours at exp(-2) of the peak) 0.048
and 0.008 mm; with neighbours at 0.3, 0.5, 0.8, 0.9 of the peak 0.039, 0.037, 0.035, 0.036 mm and 0.0010,
0.00016, 0.00044, 0.0018 mm. 0.5 (WIDTH_FACTOR ln 2) misses the goal least; on a smooth reach with 10 basis
functions it gives 0.31 mm (LWR 8.6, 0.8: 0.19 mm), with 50 about 0.001 mm for every width (LWR 0.46 mm).

The columns are scaled to unit norm before solving the normal equations, with a ridge of RIDGE on that unit
diagonal: the basis functions near t = tau see only samples where the gate is small, and the scaling lets them be
fitted as exactly as the others (an unscaled ridge of 1e-6 of the mean diagonal pulls them towards 0: the goal
was missed by 0.004 mm instead of 0.0002 mm). A basis function that sees no data keeps weight 0.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from learning.dmp import canonical

#: h_i (c_i - c_{i+1})^2: each Gaussian is at exp(-WIDTH_FACTOR) = 1/2 of its peak at its neighbours' centres.
WIDTH_FACTOR = math.log(2.0)
#: Format version 1's widths (the LWR fit's), kept so that its files reproduce their rollouts exactly.
WIDTH_FACTOR_V1 = 2.0
#: Ridge added to the unit diagonal of the scaled normal equations: keeps them solvable when samples are few or
#: clustered (the sharp-turn figures above are the same for 1e-12..1e-6, and 0.05 % apart at 1e-4).
RIDGE = 1e-10


def basis(n_basis: int, width_factor: float = WIDTH_FACTOR) -> tuple[np.ndarray, np.ndarray]:
    """Centres c_i and widths h_i of n_basis Gaussians over the phase."""
    centres = np.exp(-canonical.ALPHA * np.linspace(0.0, 1.0, n_basis))
    spacing = np.abs(np.diff(centres))
    spacing = np.concatenate([spacing, spacing[-1:]])
    widths = width_factor / spacing**2
    return centres, widths


@njit(cache=True)
def design_matrix(s, centres, widths):
    """X (len(s), n_basis) with f(s_k) = X[k] @ w: row k is gate(s_k) psi_i(s_k) / sum_i psi_i(s_k), with the
    same cut-off as evaluate_into (psi below exp(-40) counts as 0), so the fit sees the forcing term it plays."""
    n_basis = centres.shape[0]
    X = np.zeros((s.shape[0], n_basis))
    for k in range(s.shape[0]):
        xi = canonical.gate(s[k])
        if xi == 0.0:
            continue
        total = 0.0
        for i in range(n_basis):
            d = s[k] - centres[i]
            a = widths[i] * d * d
            if a <= 40.0:
                X[k, i] = math.exp(-a)
                total += X[k, i]
        scale = xi / total
        for i in range(n_basis):
            X[k, i] *= scale
    return X


def fit_weights(s: np.ndarray, targets: np.ndarray, centres: np.ndarray, widths: np.ndarray):
    """Least-squares weights (n_channels, n_basis) for target forcing terms `targets` (N, n_channels) at phases
    s (N,).

    Returns the weights and the fitted forcing term at the samples (N, n_channels), for the residual."""
    X = design_matrix(s, centres, widths)
    gram = X.T @ X
    norms = np.sqrt(np.diag(gram))
    seen = norms > 0.0
    scale = np.where(seen, 1.0 / np.where(seen, norms, 1.0), 0.0)  # unseen columns: scaled to 0, weight 0
    scaled = gram * np.outer(scale, scale)
    scaled[np.diag_indices_from(scaled)] += np.where(seen, RIDGE, 1.0)
    weights = np.ascontiguousarray((np.linalg.solve(scaled, scale[:, None] * (X.T @ targets)) * scale[:, None]).T)
    return weights, X @ weights.T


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
