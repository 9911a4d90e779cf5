"""The public API of learning.segmentation: reproducibility across workers, preprocessing, labels, recovery."""

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from learning.segmentation import Segment, SegmentationSettings, segment
from learning.segmentation.preprocess import fit_preprocessing, moving_average
from learning.segmentation.result import compact_labels, segments_of
from learning.segmentation.synthetic import stable_dynamics, switching_var
from learning.tabular import read_numeric_csv


def matched_accuracy(estimated, truth):
    est, tru = np.concatenate(estimated), np.concatenate(truth)
    _, e = np.unique(est, return_inverse=True)
    _, t = np.unique(tru, return_inverse=True)
    overlap = np.zeros((e.max() + 1, t.max() + 1))
    np.add.at(overlap, (e, t), 1)
    r, c = linear_sum_assignment(-overlap)
    return overlap[r, c].sum() / est.size


def test_same_seed_same_result_with_one_and_two_workers():
    rng = np.random.default_rng(5)
    series, _ = switching_var([90, 80, 70], stable_dynamics(3, 3, rng), 0.2, 30, [[0, 1, 2]] * 3, rng)
    runs = [segment(series, SegmentationSettings(chains=3, iterations=12, seed=11, workers=w, split_merge=1))
            for w in (1, 2)]
    a, b = (r.to_json_dict() for r in runs)
    assert (a["settings"].pop("workers"), b["settings"].pop("workers")) == (1, 2)
    assert a == b          # labels, scores, traces, final states and generator states alike
    assert a["best_chain"] == runs[0].best_chain
    other = segment(series, SegmentationSettings(chains=3, iterations=12, seed=12, workers=1, split_merge=1))
    assert other.to_json_dict()["traces"] != a["traces"]


def test_recovers_five_behaviours_that_differ_only_in_dynamics():
    """Switching VAR(1), d = 4, 5 behaviours with the same noise, shared over 3 series: >= 95% after matching."""
    rng = np.random.default_rng(2)
    dyn = stable_dynamics(5, 4, rng)
    series, truth = switching_var([350, 350, 350], dyn, 0.3, 50, [[0, 1, 2, 3, 4], [0, 1, 2, 3, 4], [0, 1, 2, 3, 4]],
                                  rng)
    series = [s * np.array([1.0, 20.0, 0.05, 3.0]) + np.array([5.0, -2.0, 0.0, 100.0]) for s in series]  # raw units
    result = segment(series, SegmentationSettings(chains=2, iterations=120, seed=0, workers=2))
    acc = matched_accuracy([lab[1:] for lab in result.labels], [t[1:] for t in truth])
    assert acc >= 0.95, (acc, result.n_primitives)


def test_labels_and_segments_are_compact_and_cover_every_row():
    z = [np.array([7, 7, 3, 3, 7]), np.array([9, 3])]
    labels = compact_labels(z, ar_order=1)
    assert [lab.tolist() for lab in labels] == [[0, 0, 0, 1, 1, 0], [2, 2, 1]]
    assert segments_of(labels[0]) == [Segment(0, 3, 0), Segment(3, 5, 1), Segment(5, 6, 0)]


def test_preprocessing_is_pooled_reversible_and_drops_constant_channels():
    rng = np.random.default_rng(1)
    a = np.column_stack([np.cumsum(rng.normal(size=50)) * 10 + 3, np.full(50, 4.2), rng.normal(size=50)])
    b = np.column_stack([np.cumsum(rng.normal(size=40)) * 10, np.full(40, 4.2), rng.normal(size=40) + 1])
    pre = fit_preprocessing([a, b])
    scaled = pre.apply([a, b])
    assert pre.dropped_channels == (1,) and list(pre.kept_channels) == [0, 2]
    assert [s.shape for s in scaled] == [(50, 2), (40, 2)]
    diffs = np.vstack([np.diff(s, axis=0) for s in scaled])
    assert np.vstack(scaled).mean(axis=0) == pytest.approx(np.zeros(2), abs=1e-12)
    assert diffs.std(axis=0) == pytest.approx([1.0, 1.0])
    np.testing.assert_allclose(pre.invert(scaled[0]), a[:, [0, 2]], atol=1e-12)
    d = pre.to_dict()
    assert d["smooth_radius"] == 0 and len(d["scale"]) == 2 and d["dropped_channels"] == [1]
    result = segment([a, b], SegmentationSettings(chains=1, iterations=5, workers=1))
    assert np.isfinite(result.log_joint) and [len(lab) for lab in result.labels] == [50, 40]
    assert result.preprocessing["dropped_channels"] == [1]


def test_a_channel_that_barely_moves_is_dropped_and_one_that_moves_is_kept():
    t = np.linspace(0.0, 1.0, 30)[:, None]
    still = np.hstack([t ** 2, 0.3 + 2e-7 * np.sin(40 * t)])       # differences spread 5e-7
    moving = np.hstack([t ** 2, 0.3 + 2e-6 * np.sin(40 * t)])      # ... and 5e-6
    assert fit_preprocessing([still]).dropped_channels == (1,)
    assert fit_preprocessing([moving]).dropped_channels == ()
    with pytest.raises(ValueError, match="none of the 2 channels moves"):
        fit_preprocessing([np.full((30, 2), 0.5)])


@pytest.mark.parametrize("settings", [dict(), dict(intercept=True, ar_order=2, smooth_radius=2)])
def test_adding_constant_columns_leaves_the_labels_identical_at_the_same_seed(settings):
    rng = np.random.default_rng(4)
    series, _ = switching_var([70, 60], stable_dynamics(3, 2, rng), 0.2, 20, [[0, 1, 2]] * 2, rng)
    run = SegmentationSettings(chains=2, iterations=25, seed=3, workers=1, **settings)
    plain = segment(series, run)
    quaternion = np.array([0.0, 0.0, 0.7071067811865476, 0.7071067811865476])
    padded = [np.hstack([np.full((len(y), 1), 2.5), y[:, :1], np.tile(quaternion, (len(y), 1)), y[:, 1:]])
              for y in series]
    wider = segment(padded, run)
    assert [lab.tolist() for lab in wider.labels] == [lab.tolist() for lab in plain.labels]
    assert wider.log_joint == plain.log_joint
    assert wider.preprocessing["dropped_channels"] == [0, 2, 3, 4, 5]


def test_moving_average_shrinks_at_the_ends():
    y = np.arange(6, dtype=float)[:, None]
    np.testing.assert_allclose(moving_average(y, 1)[:, 0], [0.5, 1, 2, 3, 4, 4.5])


def test_bad_series_are_refused():
    with pytest.raises(ValueError, match="series 1 has 2 channels"):
        segment([np.zeros((20, 3)), np.zeros((20, 2))], SegmentationSettings(chains=1, iterations=1))
    with pytest.raises(ValueError, match="row 3, channel 1"):
        y = np.zeros((20, 2))
        y[3, 1] = np.nan
        segment([y], SegmentationSettings(chains=1, iterations=1))
    with pytest.raises(ValueError, match="select"):
        SegmentationSettings(select="best")


def test_read_numeric_csv_keeps_other_columns(tmp_path):
    f = tmp_path / "d.csv"
    f.write_text("time, x ,y,label\n0,1.5,2,a\n\n0.1,2.5,3,b\n")
    names, data, kept = read_numeric_csv(f, keep=("label", "time"))
    assert names == ["x", "y"] and data.tolist() == [[1.5, 2.0], [2.5, 3.0]]
    assert kept["label"].tolist() == ["a", "b"] and kept["time"].tolist() == ["0", "0.1"]
    _, _, kept = read_numeric_csv(f, columns=["y"], keep=("time",), keep_numeric=True)
    assert kept["time"].tolist() == [0.0, 0.1]
    with pytest.raises(ValueError, match=r"d.csv: line 2, column 'label': not a number"):
        read_numeric_csv(f, keep=("label",), keep_numeric=True)


def test_a_run_can_be_resumed_from_its_saved_chains():
    rng = np.random.default_rng(8)
    series, _ = switching_var([60, 50], stable_dynamics(2, 2, rng), 0.2, 20, [[0, 1]] * 2, rng)
    # the tempering warm-up is a fraction of each run's own budget, so 10 iterations and 5 + 5 temper differently:
    # exact continuation is checked without it
    s = dict(chains=2, workers=1, select="loglik", temper_fraction=0.0)
    straight = segment(series, SegmentationSettings(iterations=10, **s))
    half = segment(series, SegmentationSettings(iterations=5, **s))
    rest = segment(series, SegmentationSettings(iterations=5, **s), resume=half.to_json_dict())
    for resumed, full in zip(rest.traces, straight.traces):
        np.testing.assert_allclose(resumed["log_joint"], full["log_joint"][5:], rtol=1e-9)
    assert [lab.tolist() for lab in rest.labels] == [lab.tolist() for lab in straight.labels]
    assert rest.chains[0]["iterations_done"] == 10


def test_tempering_rises_from_its_start_to_exactly_one_and_no_tempered_sample_is_reported():
    from learning.segmentation.sampler import tempering_power

    s = SegmentationSettings(iterations=300, temper_fraction=1 / 3, temper_start=0.1)
    betas = [tempering_power(it, s) for it in range(300)]
    assert s.temper_iterations == 100 and betas[0] == pytest.approx(0.1)
    assert all(b1 > b0 for b0, b1 in zip(betas[:100], betas[1:101]))        # geometric, strictly rising
    assert betas[99] < 1.0 and all(b == 1.0 for b in betas[100:])
    assert all(tempering_power(it, SegmentationSettings(temper_fraction=0.0)) == 1.0 for it in (0, 10, 1000))
    rng = np.random.default_rng(8)
    series, _ = switching_var([60, 50], stable_dynamics(2, 2, rng), 0.2, 20, [[0, 1]] * 2, rng)
    r = segment(series, SegmentationSettings(chains=2, iterations=30, seed=3, workers=1, temper_fraction=0.5))
    d = r.to_json_dict()
    assert d["selected"]["warmup_ended_at_iteration"] == 15 and d["selected"]["iteration"] >= 15
    assert r.log_joint == pytest.approx(d["traces"][r.best_chain]["log_joint"][d["selected"]["iteration"]])
    with pytest.raises(ValueError, match="temper_fraction"):
        SegmentationSettings(temper_fraction=1.0)
    with pytest.raises(ValueError, match="temper_start"):
        SegmentationSettings(temper_start=0.0)


def test_a_resumed_run_is_never_tempered_again(monkeypatch):
    from learning.segmentation import sampler

    powers: list[float] = []
    original = sampler.sweep

    def spy(state, settings, rng, iteration, traces=None, temper=True):
        out = original(state, settings, rng, iteration, traces, temper)
        powers.append(state.power)
        return out

    monkeypatch.setattr(sampler, "sweep", spy)
    rng = np.random.default_rng(8)
    series, _ = switching_var([60, 50], stable_dynamics(2, 2, rng), 0.2, 20, [[0, 1]] * 2, rng)
    first = segment(series, SegmentationSettings(chains=1, iterations=6, workers=1, temper_fraction=0.5))
    assert powers[:3] == [pytest.approx(0.1), pytest.approx(0.1 ** (2 / 3)), pytest.approx(0.1 ** (1 / 3))]
    assert powers[3:] == [1.0] * 3
    powers.clear()
    rest = segment(series, SegmentationSettings(chains=1, iterations=30, workers=1, temper_fraction=0.5),
                   resume=first.to_json_dict())
    assert powers == [1.0] * 30                      # 30 x 0.5 would otherwise re-temper iterations 6-14
    assert rest.to_json_dict()["selected"]["warmup_ended_at_iteration"] == 0
    with pytest.raises(ValueError, match="would temper all"):
        SegmentationSettings(iterations=1, temper_fraction=0.6)


def test_held_series_keep_their_labels_and_a_new_series_reuses_their_behaviour():
    """Two series held with their true labels (behaviours 0 and 1, labelled 4 and 7), in the scaling fitted to
    them; a new series making behaviours 0 and 2 is segmented given them: its 0 rows take label 4, its 2 rows one
    new label above every held one."""
    rng = np.random.default_rng(4)
    dyn = stable_dynamics(3, 3, rng)
    series, truth = switching_var([200, 200, 200], dyn, 0.3, 40, [[0, 1], [0, 1], [0, 2]], rng)
    names = np.array([4, 7, 99])
    held = [names[t] for t in truth[:2]] + [None]
    pre = fit_preprocessing(series[:2]).to_dict()
    result = segment(series, SegmentationSettings(chains=2, iterations=80, seed=0, workers=1), held=held,
                     preprocessing=pre)
    assert result.preprocessing == pre
    for i in (0, 1):
        assert np.array_equal(result.labels[i], held[i])
    new, t = result.labels[2][1:], truth[2][1:]
    assert np.mean(new[t == 0] == 4) >= 0.9
    grown = new[t == 2]
    label = np.bincount(grown).argmax()
    assert label > 7 and np.mean(grown == label) >= 0.9


def test_held_labels_and_a_given_preprocessing_are_checked():
    rng = np.random.default_rng(5)
    series, _ = switching_var([40, 40], stable_dynamics(2, 2, rng), 0.2, 10, [[0, 1]] * 2, rng)
    settings = SegmentationSettings(chains=1, iterations=2, seed=0, workers=1)
    with pytest.raises(ValueError, match="held series 0: labels must be 40 integers"):
        segment(series, settings, held=[np.zeros(39, dtype=int), None])
    with pytest.raises(ValueError, match="every series is held"):
        segment(series, settings, held=[np.zeros(40, dtype=int)] * 2)
    with pytest.raises(ValueError, match="the preprocessing given: made for other channels"):
        segment(series, settings, preprocessing=fit_preprocessing([s[:, :1] for s in series]).to_dict())


def test_observations_in_their_own_units_get_a_prior_of_their_spread_and_are_not_rescaled():
    """Rows that are observations (stroke descriptions, AR order 0), not a time series: three kinds in the same
    order in every series, two of them alternating, each row within 0.03 of its kind. Consecutive rows are
    different kinds, so the first differences' covariance is a prior stretched along the steps between the
    alternating kinds, and it merges them;
    with `behaviour_spread` S0 = spread^2 (nu0 - d - 1) I, the rows keep their unit, and each kind is one
    behaviour."""
    from learning.segmentation.sampler import make_prior

    rng = np.random.default_rng(5)
    kinds = np.array([[0.8, 0.0, 0.0], [0.0, 0.8, 0.0], [0.0, 0.0, 0.8]])
    series = [kinds[[2, 0, 1, 0, 1, 2]] + rng.uniform(-0.03, 0.03, (6, 3)) for _ in range(6)]
    base = dict(ar_order=0, intercept=True, sticky_kappa=0.0, sample_sticky_kappa=False, chains=2,
                iterations=150, seed=0, workers=2)
    spread = SegmentationSettings(**base, behaviour_spread=0.1)
    prior = make_prior(series, spread)
    np.testing.assert_allclose(prior.S0 / (prior.nu0 - 3 - 1), 0.01 * np.eye(3))
    result = segment(series, spread)
    assert result.preprocessing["scale"] == [1.0, 1.0, 1.0]
    assert all(lab.tolist() == result.labels[0].tolist() for lab in result.labels)
    assert len(set(result.labels[0].tolist())) == 3
    stretched = segment(series, SegmentationSettings(**base))
    assert len({v for lab in stretched.labels for v in lab.tolist()}) < 3
    with pytest.raises(ValueError, match="behaviour_spread must be >= 0"):
        SegmentationSettings(behaviour_spread=-0.1)
