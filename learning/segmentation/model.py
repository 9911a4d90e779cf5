"""The BP-AR-HMM state of one chain and its collapsed scores (docs/segmentation.md, mathematics sections 1 and 4).

The state is (F, z, hyperparameters); theta and eta are instantiated only inside the moves that need them and
redrawn from their full conditionals before use, so the chain itself lives on the collapsed space. Features carry
identities (columns of F), so the feature prior is the labelled two-parameter IBP p*(F) (no 1 / prod K_h!).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import betaln, gammaln

from learning.segmentation import hmm, mniw
from learning.segmentation.preprocess import lagged


@dataclass
class Hyperparameters:
    ibp_mass: float
    ibp_conc: float
    trans_alpha: float
    sticky_kappa: float

    def as_dict(self) -> dict:
        return {"ibp_mass": self.ibp_mass, "ibp_conc": self.ibp_conc, "trans_alpha": self.trans_alpha,
                "sticky_kappa": self.sticky_kappa}


def harmonic(n_series: int, ibp_conc: float) -> float:
    """sum_{n=1..N} c / (c + n - 1): the expected total number of features per unit ibp_mass."""
    return float(sum(ibp_conc / (ibp_conc + n) for n in range(n_series)))


def log_ibp_labelled(F: np.ndarray, ibp_mass: float, ibp_conc: float) -> float:
    """log p*(F) = K+ log(mass c) - mass sum_n c/(c + n - 1) + sum_k log B(m_k, N - m_k + c)
    (docs/segmentation.md, mathematics section 1)."""
    N = F.shape[0]
    m = F.sum(axis=0)
    m = m[m > 0]
    return float(m.size * math.log(ibp_mass * ibp_conc) - ibp_mass * harmonic(N, ibp_conc)
                 + betaln(m, N - m + ibp_conc).sum())


def log_gamma_density(x: float, shape: float, rate: float) -> float:
    return float(shape * math.log(rate) - gammaln(shape) + (shape - 1.0) * math.log(x) - rate * x)


def block_starts(switch_points: np.ndarray | None, n_rows: int, ar_order: int) -> np.ndarray | None:
    """The modelled rows where a block begins, from the samples where a behaviour may change (`switch_points`;
    row j models sample j + ar_order); None when it may change at every row."""
    if switch_points is None:
        return None
    rows = np.asarray(switch_points, dtype=np.int64) - ar_order
    return np.unique(np.concatenate([[0], rows[(rows > 0) & (rows < n_rows)]])).astype(np.int64)


@dataclass
class SeriesData:
    """The model's view of the data: per series Y_i (T_i - r, d), X_i (T_i - r, dr), W_i = [X_i, Y_i]; dr = d r, plus
    one for the constant regressor of an affine model.

    `starts[i]`: where series i's behaviour may change, as the first rows of blocks (None: at every row). Within a
    block z stays put, so z is a Markov chain over blocks whose emission is the sum of its rows' (the moves go
    through ChainState's blocked kernels).
    `held[i]`: series i's features and labels are given and stay as they are (a library's stored demonstrations):
    the chain samples the other series conditioned on them, and the behaviours they use stay theirs."""

    Y: list[np.ndarray]
    X: list[np.ndarray]
    W: list[np.ndarray]
    W_all: np.ndarray
    offsets: np.ndarray
    starts: list[np.ndarray | None] | None = None
    held: np.ndarray | None = None

    @classmethod
    def from_scaled(cls, series: list[np.ndarray], ar_order: int, intercept: bool = False,
                    switch_points: list[np.ndarray | None] | None = None,
                    held: list[bool] | None = None) -> "SeriesData":
        Ys, Xs, Ws = [], [], []
        for y in series:
            Y, X = lagged(np.asarray(y, dtype=np.float64), ar_order, intercept)
            Ys.append(Y)
            Xs.append(X)
            Ws.append(np.ascontiguousarray(np.hstack([X, Y])))
        lengths = [w.shape[0] for w in Ws]
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        points = switch_points if switch_points is not None else [None] * len(series)
        if len(points) != len(series):
            raise ValueError(f"segment: {len(points)} lists of switch points for {len(series)} series")
        starts = [block_starts(p, n, ar_order) for p, n in zip(points, lengths)]
        held_rows = np.zeros(len(series), dtype=bool) if held is None else np.asarray(held, dtype=bool)
        if held_rows.shape != (len(series),):
            raise ValueError(f"segment: {held_rows.size} held flags for {len(series)} series")
        return cls(Ys, Xs, Ws, np.ascontiguousarray(np.vstack(Ws)), offsets, starts, held_rows)

    @property
    def n_series(self) -> int:
        return len(self.Y)

    def is_held(self, i: int) -> bool:
        return self.held is not None and bool(self.held[i])

    @property
    def free_series(self) -> np.ndarray:
        """The series the chain samples (all but the held ones)."""
        n = self.n_series
        return np.arange(n) if self.held is None else np.flatnonzero(~self.held)

    def length(self, i: int) -> int:
        return self.Y[i].shape[0]


class ChainState:
    """F (N, K) bool, z (all steps, global feature ids), hyperparameters, and cached statistics / scores.

    `power` is the likelihood exponent beta of tempering: the chain targets p(F, z, eta, theta) p(y | z, theta)^beta
    (beta = 1 is the model itself), and its collapsed moves p(F, z) prod_k m_beta(Y_k) with theta integrated out,
    m_beta(Y_k) = integral of p(theta_k) prod_t p(y_t | theta_k)^beta (not m(Y_k)^beta). A Gaussian likelihood raised
    to beta is, in (A, Sigma), the likelihood of beta n "observations" with beta-scaled statistics, so under the
    conjugate MNIW prior m_beta and the tempered posterior are the ordinary formulas of beta-scaled statistics with
    beta n_k observations; every marginal, posterior and emission density below goes through that one rule."""

    def __init__(self, data: SeriesData, prior: mniw.MNIWPrior, F: np.ndarray, z_all: np.ndarray,
                 hyper: Hyperparameters, power: float = 1.0, min_duration: int = 1):
        self.data = data
        self.dmin = int(min_duration)   # steps a run of one feature lasts at least (hmm module doc)
        self.prior = prior
        self.P0 = prior.block()
        self.const = prior.constants()
        self.F = np.ascontiguousarray(F, dtype=np.bool_)
        self.z_all = np.ascontiguousarray(z_all, dtype=np.int64)
        self.hyper = hyper
        self.power = float(power)
        self.recompute_stats()

    # ------------------------------------------------------------------ structure
    @property
    def K(self) -> int:
        return self.F.shape[1]

    def z(self, i: int) -> np.ndarray:
        o = self.data.offsets
        return self.z_all[o[i]:o[i + 1]]

    # ------------------------------------------------------------------ blocks (SeriesData.starts)
    def starts(self, i: int) -> np.ndarray | None:
        return None if self.data.starts is None else self.data.starts[i]

    def block_lengths(self, i: int) -> np.ndarray:
        s = self.starts(i)
        return np.diff(np.append(s, self.data.length(i)))

    def blocked_ll(self, i: int, ll: np.ndarray) -> np.ndarray:
        """Per-row emission log-likelihoods of series i summed over its blocks (unchanged when unblocked)."""
        s = self.starts(i)
        return ll if s is None else np.ascontiguousarray(np.add.reduceat(ll, s, axis=0))

    def blocked_z(self, i: int, z_i: np.ndarray) -> np.ndarray | None:
        """Series i's labels per block; None when they change inside a block (a z of probability 0)."""
        s = self.starts(i)
        if s is None:
            return z_i
        zb = np.ascontiguousarray(z_i[s])
        return zb if np.array_equal(np.repeat(zb, self.block_lengths(i)), z_i) else None

    def ffbs(self, i: int, ll: np.ndarray, act: np.ndarray, eta: np.ndarray, u: np.ndarray, z_i: np.ndarray,
             sample: bool) -> tuple[float, float]:
        """hmm.ffbs on series i's blocks: z_i (rows) is drawn (sample) or scored as a chain over blocks."""
        s = self.starts(i)
        if s is None:
            return hmm.ffbs(ll, act, eta, u, z_i, sample, self.dmin)
        llb = self.blocked_ll(i, ll)
        if sample:
            zb = np.empty(s.size, dtype=np.int64)
            out = hmm.ffbs(llb, act, eta, np.ascontiguousarray(u[:s.size]), zb, True, self.dmin)
            z_i[:] = np.repeat(zb, self.block_lengths(i))
            return out
        zb = self.blocked_z(i, z_i)
        if zb is None:
            return -math.inf, float(hmm.forward_loglik(llb, act, eta, self.dmin))
        return hmm.ffbs(llb, act, eta, np.ascontiguousarray(u[:s.size]), zb, False, self.dmin)

    def forward_loglik(self, i: int, ll: np.ndarray, act: np.ndarray, eta: np.ndarray) -> float:
        """log p(y_i | f_i, eta, theta), z summed out over series i's blocks."""
        return float(hmm.forward_loglik(self.blocked_ll(i, ll), act, eta, self.dmin))

    def transition_counts(self, i: int) -> np.ndarray:
        return hmm.transition_counts(self.blocked_z(i, self.z(i)), self.K, self.dmin)

    def active(self, i: int) -> np.ndarray:
        return np.flatnonzero(self.F[i]).astype(np.int64)

    def owners(self) -> np.ndarray:
        return self.F.sum(axis=0).astype(np.int64)

    def free_features(self, F: np.ndarray | None = None) -> np.ndarray:
        """Per feature of F (default the state's), whether no held series owns it (a held series' features are its
        own as given; only the others can be split, merged, born or die; held rows never change)."""
        F = self.F if F is None else F
        if self.data.held is None or not self.data.held.any():
            return np.ones(F.shape[1], dtype=bool)
        return ~F[self.data.held].any(axis=0)

    def recompute_stats(self) -> None:
        """Statistics from scratch (also stops the drift of running sums) and the cached log m(Y_k)."""
        D = self.P0.shape[0]
        self.raw = np.zeros((self.K, D, D))
        self.counts = np.zeros(self.K, dtype=np.int64)
        mniw.accumulate_stats(self.data.W_all, self.z_all, self.K, self.raw, self.counts)
        self.logm = self.log_marginal_of(self.raw, self.counts)

    def series_stats(self, i: int, z_i: np.ndarray, feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Statistics of series i's steps under labels z_i, per feature of `feats` (global ids)."""
        local = np.full(max(int(feats.max()), int(z_i.max())) + 1, -1, dtype=np.int64)
        local[feats] = np.arange(feats.size)
        zl = local[z_i]
        if (zl < 0).any():
            raise AssertionError("series labels outside the features given")
        D = self.P0.shape[0]
        raw = np.zeros((feats.size, D, D))
        counts = np.zeros(feats.size, dtype=np.int64)
        mniw.accumulate_stats(self.data.W[i], zl, feats.size, raw, counts)
        return raw, counts

    def add_feature(self) -> int:
        """Append an empty column; returns its id."""
        D = self.P0.shape[0]
        self.F = np.ascontiguousarray(np.hstack([self.F, np.zeros((self.F.shape[0], 1), dtype=np.bool_)]))
        self.raw = np.concatenate([self.raw, np.zeros((1, D, D))])
        self.counts = np.concatenate([self.counts, [0]])
        self.logm = np.concatenate([self.logm, [0.0]])
        return self.K - 1

    def drop_unowned(self) -> None:
        """Remove features no series owns and relabel z compactly (no step can use an unowned feature)."""
        keep = self.F.any(axis=0)
        if keep.all():
            return
        newid = np.cumsum(keep) - 1
        if (~keep[self.z_all]).any():
            raise AssertionError("a step uses a feature that no series owns")
        self.z_all = np.ascontiguousarray(newid[self.z_all].astype(np.int64))
        self.F = np.ascontiguousarray(self.F[:, keep])
        self.raw = np.ascontiguousarray(self.raw[keep])
        self.counts = np.ascontiguousarray(self.counts[keep])
        self.logm = np.ascontiguousarray(self.logm[keep])

    # ------------------------------------------------------------------ scores
    def log_pz(self, i: int, z_i: np.ndarray | None = None, act: np.ndarray | None = None,
               trans_alpha: float | None = None, sticky_kappa: float | None = None) -> float:
        h = self.hyper
        zb = self.blocked_z(i, self.z(i) if z_i is None else z_i)
        if zb is None:
            return -math.inf
        return float(hmm.dirichlet_multinomial(zb,
                                               self.active(i) if act is None else act,
                                               h.trans_alpha if trans_alpha is None else trans_alpha,
                                               h.sticky_kappa if sticky_kappa is None else sticky_kappa, self.dmin))

    def log_pF(self, F: np.ndarray | None = None) -> float:
        return log_ibp_labelled(self.F if F is None else F, self.hyper.ibp_mass, self.hyper.ibp_conc)

    def log_joint(self) -> float:
        """Collapsed log p(y, F, z | hyperparameters) of docs/segmentation.md, mathematics section 4."""
        return (self.log_pF() + sum(self.log_pz(i) for i in range(self.data.n_series))
                + float(self.logm.sum()))

    # ------------------------------------------------------------------ tempered densities (see the class doc)
    def _tempered(self, raw: np.ndarray, counts) -> tuple[np.ndarray, np.ndarray]:
        return (np.ascontiguousarray(raw, dtype=np.float64) * self.power,
                np.ascontiguousarray(counts, dtype=np.float64) * self.power)

    def log_marginal_of(self, raw: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """log m_beta(Y_k) for each statistic (raw (n, D, D), counts (n,)); 0 for an empty one."""
        out = np.zeros(raw.shape[0])
        mniw.log_marginal_all(*self._tempered(raw, counts), self.P0, self.const, out)
        return out

    def log_marginal_one(self, raw: np.ndarray, n: int) -> float:
        return float(self.log_marginal_of(raw[None], np.array([n]))[0])

    def posterior_means(self, raw: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Auxiliary emissions (A-hat, lower Cholesky of Sigma-hat) of the tempered posterior, per statistic."""
        K = raw.shape[0]
        A = np.empty((K, self.prior.d, self.prior.dr))
        L = np.empty((K, self.prior.d, self.prior.d))
        if not mniw.posterior_means_all(*self._tempered(raw, counts), self.P0, self.const, A, L):
            raise FloatingPointError("auxiliary statistics are not positive definite")
        return A, L

    def draw_posterior(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """theta_k for every feature from its tempered posterior."""
        return mniw.draw_posterior(*self._tempered(self.raw, self.counts), self.prior, rng)

    def emission_loglik(self, i: int, A: np.ndarray, Lsig: np.ndarray, out: np.ndarray) -> None:
        """beta log p(y_t | theta_k) of series i's steps under each given theta, into out (T_i, K)."""
        hmm.emission_loglik(self.data.W[i], np.ascontiguousarray(A), np.ascontiguousarray(Lsig), out)
        if self.power != 1.0:
            out *= self.power

    def check(self) -> None:
        """Invariants (used by tests): every series owns a feature; z uses only features its series owns."""
        if not self.F.any(axis=1).all():
            raise AssertionError("a series owns no feature")
        for i in range(self.data.n_series):
            if not self.F[i, self.z(i)].all():
                raise AssertionError(f"series {i} uses a feature it does not own")
