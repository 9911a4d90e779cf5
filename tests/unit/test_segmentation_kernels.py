"""Kernels of the segmentation sampler against brute force, numerical integration and closed forms."""

import itertools
import math

import numpy as np
import pytest
from scipy import integrate, stats
from scipy.special import logsumexp

from learning.segmentation import hmm, mniw
from learning.segmentation.model import ChainState, Hyperparameters, SeriesData


def _tiny_hmm(rng, T=5, K=3):
    ll = rng.normal(-1.0, 1.5, size=(T, K + 1))       # one extra inactive column that must be ignored
    eta = rng.gamma(1.0, size=(K + 1, K + 1)) + 2.0 * np.eye(K + 1)
    act = np.array([0, 2, 3], dtype=np.int64)
    return ll, eta, act


def _path_allowed(path, dmin):
    """A run followed by another must last dmin steps (written out here, independently of hmm.sub_states)."""
    run = 1
    for t in range(1, len(path)):
        if path[t] == path[t - 1]:
            run += 1
        else:
            if run < dmin:
                return False
            run = 1
    return True


def _brute_force(ll, eta, act, dmin=1):
    """log p(y) and log p(z | y) for every allowed z by enumeration (uniform initial state). With a minimum
    duration, a step inside a run's first dmin - 1 steps stays with probability 1; after that, pi applies."""
    P = eta[np.ix_(act, act)]
    P = P / P.sum(axis=1, keepdims=True)
    T, Ka = ll.shape[0], act.size
    joint = {}
    for path in itertools.product(range(Ka), repeat=T):
        if not _path_allowed(path, dmin):
            continue
        lp = -math.log(Ka) + ll[0, act[path[0]]]
        run = 1
        for t in range(1, T):
            if run >= dmin:
                lp += math.log(P[path[t - 1], path[t]])
            run = run + 1 if path[t] == path[t - 1] else 1
            lp += ll[t, act[path[t]]]
        joint[path] = lp
    logZ = logsumexp(list(joint.values()))
    return logZ, {p: v - logZ for p, v in joint.items()}


DURATIONS = [1, 2, 3]


@pytest.mark.parametrize("dmin", DURATIONS)
def test_forward_matches_enumeration(dmin):
    rng = np.random.default_rng(0)
    ll, eta, act = _tiny_hmm(rng, T=6)
    logZ, _ = _brute_force(ll, eta, act, dmin)
    assert hmm.forward_loglik(ll, act, eta, dmin) == pytest.approx(logZ, abs=1e-10)


@pytest.mark.parametrize("dmin", DURATIONS)
def test_ffbs_target_mode_is_the_exact_posterior(dmin):
    rng = np.random.default_rng(1)
    ll, eta, act = _tiny_hmm(rng, T=6)
    logZ, post = _brute_force(ll, eta, act, dmin)
    for path in itertools.product(range(act.size), repeat=ll.shape[0]):
        z = act[np.array(path)]
        logq, total = hmm.ffbs(ll, act, eta, np.zeros(ll.shape[0]), z.copy(), False, dmin)
        assert logq == pytest.approx(post.get(path, -np.inf), abs=1e-9)   # -inf where a run is cut short
        assert total == pytest.approx(logZ, abs=1e-10)
    # a sequence using an inactive feature has probability zero under the proposal
    z = np.full(ll.shape[0], 1, dtype=np.int64)
    assert hmm.ffbs(ll, act, eta, np.zeros(ll.shape[0]), z, False, dmin)[0] == -np.inf


@pytest.mark.parametrize("dmin", DURATIONS)
def test_ffbs_samples_follow_the_posterior_and_report_their_probability(dmin):
    rng = np.random.default_rng(2)
    T = 4
    ll, eta, act = _tiny_hmm(rng, T=T)
    _, post = _brute_force(ll, eta, act, dmin)
    n = 20000
    counts = {}
    for _ in range(n):
        z = np.empty(T, dtype=np.int64)
        logq, _ = hmm.ffbs(ll, act, eta, rng.random(T), z, True, dmin)
        key = tuple(int(np.flatnonzero(act == v)[0]) for v in z)
        assert key in post and logq == pytest.approx(post[key], abs=1e-9)
        counts[key] = counts.get(key, 0) + 1
    for key, lp in post.items():
        p = math.exp(lp)
        assert abs(counts.get(key, 0) / n - p) < 5 * math.sqrt(p * (1 - p) / n) + 1e-3


def test_emission_loglik_matches_scipy():
    rng = np.random.default_rng(3)
    T, d, dr, K = 7, 3, 6, 2
    Y, X = rng.normal(size=(T, d)), rng.normal(size=(T, dr))
    A = rng.normal(size=(K, d, dr))
    Lsig = np.empty((K, d, d))
    for k in range(K):
        M = rng.normal(size=(d, d))
        Lsig[k] = np.linalg.cholesky(M @ M.T + np.eye(d))
    out = np.empty((T, K))
    hmm.emission_loglik(np.hstack([X, Y]), A, Lsig, out)
    for k in range(K):
        S = Lsig[k] @ Lsig[k].T
        for t in range(T):
            ref = stats.multivariate_normal(A[k] @ X[t], S).logpdf(Y[t])
            assert out[t, k] == pytest.approx(ref, abs=1e-10)


def _stats(Y, X):
    W = np.hstack([X, Y])
    return W.T @ W, Y.shape[0]


@pytest.mark.parametrize("power", [1.0, 0.37])
def test_marginal_likelihood_matches_numerical_integration_d1(power):
    """log m_beta(Y) = log of the integral of prior x likelihood^beta (beta = 1: the model; 0.37: tempering, computed
    by ChainState's rule of beta-scaled statistics with beta n observations)."""

    rng = np.random.default_rng(4)
    n = 6
    x = rng.normal(size=(n, 1))
    y = 0.7 * x + 0.5 * rng.normal(size=(n, 1))
    nu0, s0, k0 = 3.0, 0.6, 0.5
    prior = mniw.MNIWPrior(nu0=nu0, S0=np.array([[s0]]), K0=np.array([[k0]]), M=np.zeros((1, 1)))
    raw, cnt = _stats(y, x)
    # the state's own data do not matter here: only its tempering rule is applied to (raw, cnt)
    state = ChainState(SeriesData.from_scaled([np.vstack([x[0:1], y])], 1), prior, np.ones((1, 1), bool),
                       np.zeros(n, np.int64), Hyperparameters(1.0, 1.0, 1.0, 1.0), power=power)
    lm = state.log_marginal_one(raw, cnt)
    if power == 1.0:
        assert lm == pytest.approx(mniw.log_marginal(raw, cnt, prior.block(), prior.constants()), abs=1e-12)

    # vectorised trapezoid rule over (A, log sigma^2); the prior densities are written out independently
    a = np.linspace(-6.0, 6.0, 1201)[:, None]
    u = np.linspace(-9.0, 4.0, 1301)[None, :]           # u = log sigma^2 (Jacobian sigma^2)
    sig2 = np.exp(u)
    lp = (nu0 / 2) * math.log(s0 / 2) - math.lgamma(nu0 / 2) - (nu0 / 2 + 1) * u - s0 / (2 * sig2)  # IG(nu0/2, s0/2)
    lp = lp - 0.5 * np.log(2 * math.pi * sig2 / k0) - k0 * a ** 2 / (2 * sig2)                   # N(0, sig2 / k0)
    resid2 = ((y[:, 0][None, None, :] - a[..., None] * x[:, 0][None, None, :]) ** 2).sum(-1)
    lp = lp + power * (-0.5 * n * np.log(2 * math.pi * sig2) - resid2 / (2 * sig2)) + u
    f = np.exp(lp - lm)
    val = integrate.trapezoid(integrate.trapezoid(f, u[0], axis=1), a[:, 0])
    assert val == pytest.approx(1.0, rel=1e-5)


def test_marginal_likelihood_chib_identity_d2_r2():
    """log m(Y) = log p(Y | theta) + log p(theta) - log p(theta | Y) for any theta (exact in any dimension)."""
    rng = np.random.default_rng(5)
    d, dr, n = 2, 4, 9
    X, Y = rng.normal(size=(n, dr)), rng.normal(size=(n, d))
    M = 0.1 * rng.normal(size=(d, dr))
    S0 = np.array([[0.8, 0.2], [0.2, 0.5]])
    K0 = 0.5 * np.eye(dr) + 0.1
    prior = mniw.MNIWPrior(nu0=d + 2.5, S0=S0, K0=K0, M=M)
    raw, cnt = _stats(Y, X)
    lm = mniw.log_marginal(raw, cnt, prior.block(), prior.constants())
    Sxx = X.T @ X + K0
    Syx = Y.T @ X + M @ K0
    Syy = Y.T @ Y + M @ K0 @ M.T
    Mn = Syx @ np.linalg.inv(Sxx)
    Psi = S0 + Syy - Syx @ np.linalg.inv(Sxx) @ Syx.T
    A = Mn + 0.1
    Sig = Psi / (prior.nu0 + n - d - 1)
    log_lik = sum(stats.multivariate_normal(A @ X[t], Sig).logpdf(Y[t]) for t in range(n))
    log_prior = (stats.invwishart(prior.nu0, S0).logpdf(Sig)
                 + stats.matrix_normal(M, Sig, np.linalg.inv(K0)).logpdf(A))
    log_post = (stats.invwishart(prior.nu0 + n, Psi).logpdf(Sig)
                + stats.matrix_normal(Mn, Sig, np.linalg.inv(Sxx)).logpdf(A))
    assert lm == pytest.approx(log_lik + log_prior - log_post, abs=1e-8)
    # zero steps: m = 1
    assert mniw.log_marginal(np.zeros_like(raw), 0, prior.block(), prior.constants()) == 0.0


def test_posterior_mean_and_draws_match_the_closed_form():
    rng = np.random.default_rng(6)
    d, dr, n = 2, 2, 40
    X = rng.normal(size=(n, dr))
    Y = X @ np.array([[0.9, -0.2], [0.1, 0.5]]).T + 0.3 * rng.normal(size=(n, d))
    prior = mniw.MNIWPrior(nu0=d + 2.0, S0=0.5 * np.eye(d), K0=0.5 * np.eye(dr), M=np.zeros((d, dr)))
    raw, cnt = _stats(Y, X)
    Sxx = X.T @ X + prior.K0
    Syx = Y.T @ X
    Mn = Syx @ np.linalg.inv(Sxx)
    Psi = prior.S0 + Y.T @ Y - Syx @ np.linalg.inv(Sxx) @ Syx.T
    A = np.empty((d, dr))
    L = np.empty((d, d))
    assert mniw.posterior_mean(raw, cnt, prior.block(), prior.constants(), A, L)
    np.testing.assert_allclose(A, Mn, atol=1e-12)
    np.testing.assert_allclose(L @ L.T, Psi / (prior.nu0 + n - d - 1), atol=1e-12)
    draws = 20000
    As, Ls = mniw.draw_posterior(np.repeat(raw[None], draws, 0), np.full(draws, cnt), prior, rng)
    Sig = Ls @ np.transpose(Ls, (0, 2, 1))
    np.testing.assert_allclose(Sig.mean(0), Psi / (prior.nu0 + n - d - 1), rtol=0.03, atol=2e-4)
    np.testing.assert_allclose(As.mean(0), Mn, atol=0.01)
    # Cov(vec A | Sigma) = S_xx^{-1} (x) Sigma, so E over Sigma: S_xx^{-1} (x) E[Sigma]
    cov_a00 = np.var(As[:, 0, 0])
    ref = np.linalg.inv(Sxx)[0, 0] * (Psi / (prior.nu0 + n - d - 1))[0, 0]
    assert cov_a00 == pytest.approx(ref, rel=0.05)


@pytest.mark.parametrize("dmin", DURATIONS)
def test_dirichlet_multinomial_chib_identity(dmin):
    """log p(z | f) = log p(z | pi) + log p(pi) - log p(pi | z) for any pi, with the 1/K_i initial state; with a
    minimum duration only the steps after a run's first dmin - 1 count as transitions."""
    rng = np.random.default_rng(7)
    act = np.array([1, 3, 4], dtype=np.int64)
    runs = rng.integers(dmin, dmin + 4, size=12)
    labels = [int(rng.integers(3))]
    for _ in runs[1:]:
        labels.append(int((labels[-1] + rng.integers(1, 3)) % 3))
    local = np.repeat(labels, runs)
    z = act[local]
    alpha, kappa = 0.7, 4.0
    ref = -math.log(3)
    position = np.ones(z.size, dtype=int)            # 1-based position of each step in its run
    for t in range(1, z.size):
        position[t] = position[t - 1] + 1 if local[t] == local[t - 1] else 1
    free = [t for t in range(z.size - 1) if position[t] >= dmin]
    for j in range(3):
        b = alpha + kappa * (np.arange(3) == j)
        nxt = [local[t + 1] for t in free if local[t] == j]
        counts = np.bincount(nxt, minlength=3)
        pi = (counts + b) / (counts + b).sum()
        ref += (np.sum(counts * np.log(pi)) + stats.dirichlet(b).logpdf(pi)
                - stats.dirichlet(b + counts).logpdf(pi))
    assert hmm.dirichlet_multinomial(z, act, alpha, kappa, dmin) == pytest.approx(ref, abs=1e-9)
    bad = z.copy()
    bad[5] = 2
    assert hmm.dirichlet_multinomial(bad, act, alpha, kappa, dmin) == -np.inf
    assert hmm.transition_counts(z, 5, dmin).sum() == len(free)
    if dmin > 1:   # the second run cut to dmin - 1 steps, the third taking the rest: probability 0
        start2, start3 = runs[0], runs[0] + runs[1]
        cut = local.copy()
        cut[start2 + dmin - 1:start3] = local[start3]
        assert not _path_allowed(tuple(cut), dmin)
        assert hmm.dirichlet_multinomial(act[cut], act, alpha, kappa, dmin) == -np.inf


def test_running_statistics_match_from_scratch():
    rng = np.random.default_rng(8)
    W = rng.normal(size=(50, 3))
    z = rng.integers(0, 4, size=50)
    raw = np.empty((4, 3, 3))
    cnt = np.empty(4, dtype=np.int64)
    mniw.accumulate_stats(W, z, 4, raw, cnt)
    for k in range(4):
        np.testing.assert_allclose(raw[k], W[z == k].T @ W[z == k], atol=1e-12)
        assert cnt[k] == (z == k).sum()
    out = np.empty((3, 3))
    mniw.window_stats(W, 10, 25, out)
    np.testing.assert_allclose(out, W[10:25].T @ W[10:25], atol=1e-12)


def test_scaled_forward_matches_log_space_even_when_evidence_underflows():
    rng = np.random.default_rng(9)
    ll, eta, act = _tiny_hmm(rng, T=6)
    E, rowmax = np.empty_like(ll), np.empty(ll.shape[0])
    hmm.scaled_evidence(ll, E, rowmax)
    assert hmm.forward_loglik_scaled(ll, E, rowmax, act, eta, 1) == pytest.approx(
        hmm.forward_loglik(ll, act, eta, 1), abs=1e-10)
    ll[:, 1] = 900.0          # an inactive feature dominates every step by far: exp-evidence of act underflows
    hmm.scaled_evidence(ll, E, rowmax)
    ref = hmm.forward_loglik(ll, act, eta, 1)
    assert np.isfinite(ref)
    assert hmm.forward_loglik_scaled(ll, E, rowmax, act, eta, 1) == pytest.approx(ref, abs=1e-10)


def _quadrature_log_marginal_ratio(Y: np.ndarray, X: np.ndarray, prior, lm: float) -> float:
    """log of the integral over log sigma^2 of p(sigma^2) N(Y; 0, sigma^2 G) / exp(lm), the regression
    coefficients integrated in closed form (G = I + X K0^-1 X^T, M = 0; d = 1): 0 when lm is log m(Y)."""
    n, nu0, s0 = Y.size, prior.nu0, float(prior.S0[0, 0])
    G = np.eye(n) + X @ np.linalg.inv(prior.K0) @ X.T
    sign, logdet_G = np.linalg.slogdet(G)
    assert sign > 0
    quad = Y @ np.linalg.solve(G, Y)
    u = np.linspace(-12.0, 6.0, 20001)                          # u = log sigma^2
    sig2 = np.exp(u)
    log_f = ((nu0 / 2) * math.log(s0 / 2) - math.lgamma(nu0 / 2) - (nu0 / 2 + 1) * u - s0 / (2 * sig2)
             - 0.5 * (n * np.log(2 * math.pi * sig2) + logdet_G) - quad / (2 * sig2) + u)
    return math.log(integrate.trapezoid(np.exp(log_f - lm), u))


def test_affine_model_marginal_and_conditional_against_brute_force():
    """The affine model y_t = a y_{t-1} + b + e_t as the sampler builds it (SeriesData with the constant regressor,
    make_prior's K0 with k0_intercept): its log m(Y) against a one-dimensional quadrature of the Gaussian marginal
    given sigma^2 (a and b integrated in closed form, written out independently), and its posterior mean of (a, b)
    against the ridge solution."""
    from learning.segmentation.model import SeriesData
    from learning.segmentation.sampler import make_prior
    from learning.segmentation.settings import SegmentationSettings

    rng = np.random.default_rng(8)
    y = np.empty(12)
    y[0] = 1.5
    for t in range(1, y.size):
        y[t] = 0.6 * y[t - 1] + 0.8 + 0.3 * rng.normal()     # an attractor at 2.0
    series = [y[:, None]]
    settings = SegmentationSettings(intercept=True, k0_intercept=0.2, k0_scale=0.5)
    prior = make_prior(series, settings)
    data = SeriesData.from_scaled(series, 1, intercept=True)
    np.testing.assert_allclose(data.X[0][:, 1], 1.0)
    np.testing.assert_allclose(prior.K0, np.diag([0.5, 0.2]))
    raw, cnt = _stats(data.Y[0], data.X[0])
    lm = mniw.log_marginal(raw, cnt, prior.block(), prior.constants())

    X, Y = data.X[0], data.Y[0][:, 0]
    assert _quadrature_log_marginal_ratio(Y, X, prior, lm) == pytest.approx(0.0, abs=1e-6)

    A = np.empty((1, 2))
    L = np.empty((1, 1))
    assert mniw.posterior_mean(raw, cnt, prior.block(), prior.constants(), A, L)
    ridge = np.linalg.solve(X.T @ X + prior.K0, X.T @ Y)
    np.testing.assert_allclose(A[0], ridge, atol=1e-12)
    assert A[0, 1] / (1 - A[0, 0]) == pytest.approx(2.0, abs=0.5)   # the attractor is found


def test_mixture_marginal_and_conditional_against_brute_force():
    """The mixture y_t = b + e_t (AR order 0 with the intercept, as the strokes model builds it): every row is
    modelled, X is the constant alone; log m(Y) against a quadrature over sigma^2 with b integrated in closed form,
    and the posterior mean of b against the shrunk sample mean."""
    from learning.segmentation.model import SeriesData
    from learning.segmentation.sampler import make_prior
    from learning.segmentation.settings import SegmentationSettings

    rng = np.random.default_rng(9)
    series = [(1.2 + 0.4 * rng.normal(size=9))[:, None]]
    settings = SegmentationSettings(ar_order=0, intercept=True, k0_intercept=0.3)
    prior = make_prior(series, settings)
    data = SeriesData.from_scaled(series, 0, intercept=True)
    assert data.Y[0].shape == (9, 1) and np.all(data.X[0] == 1.0)
    np.testing.assert_allclose(prior.K0, [[0.3]])
    raw, cnt = _stats(data.Y[0], data.X[0])
    lm = mniw.log_marginal(raw, cnt, prior.block(), prior.constants())

    Y, n, k0 = data.Y[0][:, 0], 9, 0.3
    assert _quadrature_log_marginal_ratio(Y, np.ones((n, 1)), prior, lm) == pytest.approx(0.0, abs=1e-6)
    A = np.empty((1, 1))
    L = np.empty((1, 1))
    assert mniw.posterior_mean(raw, cnt, prior.block(), prior.constants(), A, L)
    assert A[0, 0] == pytest.approx(Y.sum() / (n + k0), abs=1e-12)


def test_data_no_run_of_the_minimum_duration_can_explain_leave_z_untouched():
    """Feature 0 can explain only the first two steps, feature 1 only the rest: no z with runs of 3 or more."""
    ll = np.full((6, 2), -np.inf)
    ll[:2, 0] = 0.0
    ll[2:, 1] = 0.0
    act = np.array([0, 1], dtype=np.int64)
    eta = np.ones((2, 2))
    assert hmm.forward_loglik(ll, act, eta, 2) > -np.inf      # a run of 2 is allowed at dmin 2
    assert hmm.forward_loglik(ll, act, eta, 3) == -np.inf
    z = np.full(6, 7, dtype=np.int64)
    logq, total = hmm.ffbs(ll, act, eta, np.full(6, 0.5), z, True, 3)
    assert logq == -np.inf and total == -np.inf and (z == 7).all()


def _blocked_state(ll_rows: int, starts_samples, K: int = 4) -> ChainState:
    """A one-series state of ll_rows modelled rows (AR order 1) whose behaviour may change only at the given
    samples; its data do not matter here (the kernels get their emission matrix directly)."""
    y = np.linspace(0.0, 1.0, ll_rows + 1)[:, None]
    prior = mniw.MNIWPrior(nu0=3.0, S0=np.array([[0.5]]), K0=np.array([[1.0]]), M=np.zeros((1, 1)))
    data = SeriesData.from_scaled([y], 1, switch_points=[np.asarray(starts_samples)])
    return ChainState(data, prior, np.ones((1, K), bool), np.zeros(ll_rows, np.int64),
                      Hyperparameters(1.0, 1.0, 1.0, 1.0))


def test_blocked_chain_against_enumeration_over_block_constant_paths():
    """Rows 0-1, 2, 3-5 form three blocks (switches at samples 3 and 4): log p(y), the exact posterior of every
    block-constant z, and q = -inf for a z that changes inside a block, by enumeration of the row-level chain in
    which a row inside a block repeats its label with probability 1 and pi applies at a block's first row."""
    rng = np.random.default_rng(11)
    ll, eta, act = _tiny_hmm(rng, T=6)
    state = _blocked_state(6, [3, 4])
    np.testing.assert_array_equal(state.starts(0), [0, 2, 3])
    P = eta[np.ix_(act, act)]
    P = P / P.sum(axis=1, keepdims=True)
    first = {0, 2, 3}
    joint = {}
    for path in itertools.product(range(act.size), repeat=6):
        if any(path[t] != path[t - 1] for t in range(1, 6) if t not in first):
            continue
        lp = -math.log(act.size) + sum(ll[t, act[path[t]]] for t in range(6))
        lp += sum(math.log(P[path[t - 1], path[t]]) for t in (2, 3))
        joint[path] = lp
    assert len(joint) == act.size ** 3
    logZ = logsumexp(list(joint.values()))
    assert state.forward_loglik(0, ll, act, eta) == pytest.approx(logZ, abs=1e-10)
    for path, lp in joint.items():
        logq, total = state.ffbs(0, ll, act, eta, np.zeros(6), act[np.array(path)], False)
        assert logq == pytest.approx(lp - logZ, abs=1e-9)
        assert total == pytest.approx(logZ, abs=1e-10)
    inside = act[np.array([0, 1, 1, 1, 1, 1])]          # changes between rows 0 and 1, inside the first block
    assert state.ffbs(0, ll, act, eta, np.zeros(6), inside, False)[0] == -np.inf
    assert state.log_pz(0, inside, act) == -np.inf
    # drawn sequences are block-constant, with their exact posterior probability
    for _ in range(200):
        z = np.empty(6, dtype=np.int64)
        logq, _ = state.ffbs(0, ll, act, eta, rng.random(6), z, True)
        key = tuple(int(np.flatnonzero(act == v)[0]) for v in z)
        assert key in joint and logq == pytest.approx(joint[key] - logZ, abs=1e-9)


def test_blocked_transitions_count_only_between_blocks():
    state = _blocked_state(6, [3, 4])
    z = np.array([1, 1, 1, 2, 2, 2], dtype=np.int64)     # blocks 1 | 1 | 2: one stay, one change
    state.z_all[:] = z
    counts = state.transition_counts(0)
    assert counts.sum() == 2 and counts[1, 1] == 1 and counts[1, 2] == 1
    act = np.arange(4, dtype=np.int64)
    alpha, kappa = 1.0, 1.0
    assert state.log_pz(0, z, act) == pytest.approx(
        hmm.dirichlet_multinomial(np.array([1, 1, 2]), act, alpha, kappa, 1), abs=1e-12)
