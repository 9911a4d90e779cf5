"""Named segmentation models: their settings, the flags that override them, and what a result records."""

import json

import numpy as np
import pytest

from controller.cli import main
from learning.segmentation.models import MODELS, model_named
from learning.segmentation.settings import SegmentationSettings
from learning.segmentation.synthetic import stable_dynamics, switching_var


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demos")
    rng = np.random.default_rng(0)
    series, _ = switching_var([60, 50], stable_dynamics(2, 2, rng), 0.2, 20, [[0, 1]] * 2, rng)
    files = []
    for n, y in enumerate(series):
        path = folder / f"demo{n}.csv"
        path.write_text("t,a,b\n" + "".join(f"{0.1 * t:.2f},{y[t, 0]:.6f},{y[t, 1]:.6f}\n" for t in range(len(y))))
        files.append(path)
    return files


def test_a_model_is_settings_with_its_minimum_duration_in_seconds():
    affine = model_named("affine2")
    at10, at30 = affine.settings(10.0), affine.settings(30.0)
    assert (at10.ar_order, at10.intercept, at10.min_duration) == (2, True, 10)
    assert at30.min_duration == 30
    assert model_named("var1").settings(10.0) == SegmentationSettings()
    paper = model_named("paper").settings(10.0, chains=3, select=None)
    assert (paper.select, paper.births, paper.ar_order, paper.chains, paper.min_duration) == ("loglik", "prior", 1, 3,
                                                                                           1)


def test_strokes_reports_the_best_grouping_of_strokes_and_the_consensus_of_a_time_series():
    strokes = model_named("strokes")
    on_series, on_strokes = strokes.settings(10.0), strokes.settings(10.0, at_rests=True)
    assert on_series == SegmentationSettings(select="consensus")     # var1 otherwise
    assert (on_strokes.select, on_strokes.ar_order, on_strokes.split_merge) == ("joint", 0, 10)
    assert strokes.settings(10.0, at_rests=True, select="consensus").select == "consensus"


def test_explicit_settings_override_the_model_and_bad_names_are_refused():
    assert model_named("paper").settings(10.0, select="joint", smooth_radius=4).select == "joint"
    with pytest.raises(ValueError, match="unknown segmentation model 'fancy' \\(known: "):
        model_named("fancy")
    with pytest.raises(ValueError, match="unknown setting 'bogus'"):
        model_named("var1").settings(10.0, bogus=1)
    with pytest.raises(ValueError, match="data rate"):
        model_named("affine2").settings(float("nan"))


def test_every_model_builds_valid_settings():
    for model in MODELS.values():
        model.settings(10.0)   # SegmentationSettings checks every value


@pytest.mark.parametrize("flags,model,select", [([], "strokes", "consensus"), (["--model", "paper"], "paper", "loglik"),
                                                (["--model", "paper", "--select", "joint"], "paper", "joint")])
def test_wmra_segment_takes_the_model_and_flags_override_it(demos, tmp_path, flags, model, select):
    out = tmp_path / "r.json"
    code = main(["segment", *map(str, demos), "--chains", "1", "--iterations", "4", "--workers", "1",
                 *flags, "--out", str(out)])
    assert code == 0
    r = json.loads(out.read_text())
    assert r["model"] == model and r["settings"]["select"] == select and r["settings"]["chains"] == 1


def test_the_configured_model_is_the_default(demos, tmp_path):
    config = tmp_path / "wmra.toml"
    config.write_text('[learning]\nmodel = "affine2"\n')
    out = tmp_path / "r.json"
    assert main(["segment", *map(str, demos), "--chains", "1", "--iterations", "3", "--workers", "1",
                 "--config", str(config), "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["model"] == "affine2" and r["settings"]["min_duration"] == 10 and r["settings"]["intercept"]


def test_the_moves_model_segments_the_moving_samples_and_a_pause_belongs_to_the_move_it_ends():
    """Two demonstrations of a move along x, a pause, the same move again further on: the segmenter is given only
    the moving samples; the pause takes the label of the move before it; the same move at two places is one
    behaviour (the real sampler, a small budget)."""
    from learning.segmentation.synthetic import minimum_jerk
    from learning.demonstrations import Demonstration
    from learning.settings import LearnSettings
    from learning.skills import bparhmm_segmenter, learn_library, stored_from_files

    rate = 10.0
    rng = np.random.default_rng(4)
    demos, pauses = [], []
    for k in range(2):
        a = np.array([0.3, 0.1 * k, 0.2])
        b, c = a + [0.2, 0.0, 0.0], a + [0.4, 0.0, 0.0]
        n_pause = int(rng.uniform(1.5, 3.0) * rate)
        pos = np.vstack([np.repeat(a[None], 5, 0), minimum_jerk(a, b, 21)[1:], np.repeat(b[None], n_pause, 0),
                         minimum_jerk(b, c, 21)[1:], np.repeat(c[None], 5, 0)])
        pos = pos + rng.normal(0.0, 2e-4, pos.shape)
        n = pos.shape[0]
        demos.append(Demonstration(name=f"d{k}", t=np.arange(n) / rate,
                                   pose=np.hstack([pos, np.tile([0.0, 1.0, 0.0, 0.0], (n, 1))]),
                                   fingers=np.zeros(n), task="push", phrases=("push",), objects={}))
        pauses.append((25, 25 + n_pause))
    settings = LearnSettings(chains=2, iterations=150, seed=0, workers=1, model="moves", channels=("position",))
    seen = []
    real = bparhmm_segmenter(settings)

    def segmenter(series):
        seen.append([s.shape[0] for s in series])
        return real(series)

    content = learn_library([stored_from_files(d) for d in demos], demos, settings, segmenter=segmenter)
    assert all(kept < d.n_samples - 20 for kept, d in zip(seen[0], demos))   # rests and pauses left out
    assert content.last_run["segmentation"]["preprocessing"]["still_left_out"]["rows"] > 40
    for d, (p0, p1) in zip(demos, pauses):
        segs = [s for s in content.segments if s.demonstration == d.name]
        labels = np.concatenate([[s.primitive_id] * (s.end_row - s.start_row) for s in segs])
        assert len(set(labels[p0:p1])) == 1 and labels[p0] == labels[p0 - 5]   # the pause: the first move's
        assert labels[10] == labels[p1 + 10]                                   # the same move, one behaviour


def test_the_rests_model_gives_each_move_from_rest_to_rest_one_behaviour():
    """Two demonstrations: a move along x, a pause, the same move further on, a pause, the fingers closing. The
    segmenter gets each move's first sample as its only switch points (with the sticky bonus off there), every
    move takes one label from its first sample to the next move's, and the same move at two places is one
    behaviour (the real sampler, a small budget)."""
    from learning.segmentation.synthetic import minimum_jerk
    from learning.demonstrations import Demonstration, StillRule, move_starts, moving_samples
    from learning.settings import LearnSettings
    from learning.skills import bparhmm_segmenter, learn_library, stored_from_files

    rate = 10.0
    rng = np.random.default_rng(5)
    demos = []
    for k in range(2):
        a = np.array([0.3, 0.1 * k, 0.2])
        b, c = a + [0.2, 0.0, 0.0], a + [0.4, 0.0, 0.0]
        p1, p2 = (int(rng.uniform(1.0, 2.0) * rate) for _ in range(2))
        pos = np.vstack([np.repeat(a[None], 5, 0), minimum_jerk(a, b, 21)[1:], np.repeat(b[None], p1, 0),
                         minimum_jerk(b, c, 21)[1:], np.repeat(c[None], p2 + 15, 0)])
        n = pos.shape[0]
        fingers = np.zeros(n)
        close_at = 5 + 20 + p1 + 20 + p2
        fingers[close_at:close_at + 10] = np.linspace(0.1, 1.0, 10)
        fingers[close_at + 10:] = 1.0
        pos = pos + rng.normal(0.0, 2e-4, pos.shape)
        demos.append(Demonstration(name=f"d{k}", t=np.arange(n) / rate,
                                   pose=np.hstack([pos, np.tile([0.0, 1.0, 0.0, 0.0], (n, 1))]),
                                   fingers=fingers, task="push", phrases=("push",), objects={}))
    settings = LearnSettings(chains=2, iterations=150, seed=0, workers=1, model="rests",
                             channels=("position", "fingers"))
    seen = []
    real = bparhmm_segmenter(settings)

    def segmenter(series, switch_points=None):
        seen.append(switch_points)
        return real(series, switch_points)

    content = learn_library([stored_from_files(d) for d in demos], demos, settings, segmenter=segmenter)
    assert seen[0] is not None and all(len(s) == 3 and s[0] == 0 for s in seen[0])   # three moves each
    run = content.last_run["segmentation"]
    assert run["preprocessing"]["moves"] == 6
    assert run["settings"]["sticky_kappa"] == 0.0 and not run["settings"]["sample_sticky_kappa"]
    move_labels = []
    for d in demos:
        moving = moving_samples(d, StillRule())
        starts = np.flatnonzero(moving)[move_starts(moving)]
        assert starts.size == 3
        segs = [s for s in content.segments if s.demonstration == d.name]
        labels = np.concatenate([[s.primitive_id] * (s.end_row - s.start_row) for s in segs])
        edges = [0, *starts[1:], d.n_samples]
        for m in range(3):   # one label from a move's first sample to the next move's
            assert len(set(labels[edges[m]:edges[m + 1]])) == 1
        move_labels.append([labels[s] for s in starts])
    assert all(x[0] == x[1] for x in move_labels)    # the same move at two places
    assert move_labels[0] == move_labels[1]
    # series that are no demonstrations are segmented whole, with the model's own sticky prior
    assert model_named("rests").settings(10.0).sticky_kappa == SegmentationSettings().sticky_kappa
