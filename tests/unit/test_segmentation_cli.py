"""`wmra segment`: the command-line contract and every bad-input case (real files, the real sampler)."""

import json

import numpy as np
import pytest

from controller.cli import main
from learning.segmentation.synthetic import stable_dynamics, switching_var


def write_csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "".join(",".join(str(v) for v in r) + "\n" for r in rows))
    return path


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demos")
    rng = np.random.default_rng(0)
    series, _ = switching_var([80, 70], stable_dynamics(3, 3, rng), 0.2, 25, [[0, 1, 2]] * 2, rng)
    files = []
    for n, y in enumerate(series):
        rows = [[f"{0.1 * t:.2f}", *[f"{v:.6f}" for v in y[t]], "reach"] for t in range(y.shape[0])]
        files.append(write_csv(folder / f"demo{n}.csv", ["t", "q1", "q2", "q3", "phase"], rows))
    return files


def test_segment_writes_the_result_and_the_plot(demos, tmp_path, capsys):
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    code = main(["segment", *map(str, demos), "--chains", "2", "--iterations", "15", "--workers", "1",
                 "--seed", "3", "--out", str(out), "--plot", str(png), "--json"])
    assert code == 0
    r = json.loads(out.read_text())
    assert r["files"] == [str(f) for f in demos]
    assert [len(lab) for lab in r["labels"]] == [80, 70]
    ids = [v for lab in r["labels"] for v in lab]
    first_seen = list(dict.fromkeys(ids))
    assert first_seen == list(range(len(first_seen))) and r["n_primitives"] == len(first_seen)
    for lab, segs in zip(r["labels"], r["segments"]):
        assert segs[0]["start"] == 0 and segs[-1]["end"] == len(lab)
        for a, b in zip(segs, segs[1:]):
            assert a["end"] == b["start"] and a["primitive"] != b["primitive"]
        for s in segs:
            assert set(lab[s["start"]:s["end"]]) == {s["primitive"]}
        assert lab[0] == lab[1]          # the row lost to AR(1) takes the first estimated label
    assert r["seed"] == 3 and r["settings"]["chains"] == 2 and 0 <= r["best_chain"] < 2
    assert np.isfinite(r["log_likelihood"]) and np.isfinite(r["log_joint"])
    assert set(r["preprocessing"]) >= {"offset", "scale", "smooth_radius"}
    assert r["channels"] == ["q1", "q2", "q3"]
    assert len(r["traces"]) == 2 and len(r["traces"][0]["log_joint"]) == 15
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = json.loads(capsys.readouterr().out)
    assert printed["n_primitives"] == r["n_primitives"]


def _expect_error(tmp_path, capsys, files, *extra, needles=()):
    out = tmp_path / "never.json"
    png = tmp_path / "never.png"
    capsys.readouterr()
    code = main(["segment", *map(str, files), "--iterations", "2", "--chains", "1", "--out", str(out),
                 "--plot", str(png), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0
    assert len(err) == 1 and err[0].startswith("wmra: error:"), err
    for n in needles:
        assert n in err[0], err[0]
    assert not out.exists() and not png.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".never")] == []
    return err[0]


GOOD_ROWS = [[f"{t}", f"{np.sin(t):.4f}", f"{np.cos(t):.4f}"] for t in range(12)]


@pytest.mark.parametrize("cell, what", [("", "empty cell"), ("abc", "not a number"), ("nan", "NaN"),
                                        ("inf", "infinite"), ("-Infinity", "infinite")])
def test_bad_cells_name_file_line_and_column(tmp_path, capsys, cell, what):
    rows = [r[:] for r in GOOD_ROWS]
    rows[4][2] = cell
    f = write_csv(tmp_path / "bad.csv", ["t", "a", "b"], rows)
    _expect_error(tmp_path, capsys, [f], needles=(str(f), "line 6", "column 'b'", what))


def test_missing_cell_is_an_error(tmp_path, capsys):
    f = tmp_path / "short.csv"
    f.write_text("t,a,b\n" + "".join(f"{t},1.0,2.0\n" for t in range(11)) + "11,1.0\n")
    _expect_error(tmp_path, capsys, [f], needles=(str(f), "line 13", "column 'b'", "missing"))


def test_too_few_rows(tmp_path, capsys):
    f = write_csv(tmp_path / "tiny.csv", ["t", "a", "b"], GOOD_ROWS[:9])
    _expect_error(tmp_path, capsys, [f], needles=(str(f), "9 data rows", "at least 10"))


def test_channel_names_must_agree(tmp_path, capsys):
    f1 = write_csv(tmp_path / "one.csv", ["t", "a", "b"], GOOD_ROWS)
    f2 = write_csv(tmp_path / "two.csv", ["t", "a", "c"], GOOD_ROWS)
    _expect_error(tmp_path, capsys, [f1, f2], needles=(str(f2), "differ"))


def test_unknown_column_and_missing_file(tmp_path, capsys):
    f = write_csv(tmp_path / "ok.csv", ["t", "a", "b"], GOOD_ROWS)
    _expect_error(tmp_path, capsys, [f], "--columns", "a,zz", needles=(str(f), "'zz'"))
    _expect_error(tmp_path, capsys, [tmp_path / "nope.csv"], needles=("nope.csv",))


def test_columns_select_channels_and_bad_numbers_are_refused(tmp_path, capsys):
    f = write_csv(tmp_path / "ok.csv", ["t", "a", "b"], GOOD_ROWS)
    _expect_error(tmp_path, capsys, [f], "--chains", "0", needles=("--chains",))
    _expect_error(tmp_path, capsys, [f], "--smooth", "-1", needles=("--smooth",))
    out = tmp_path / "a.json"
    assert main(["segment", str(f), "--columns", "a", "--chains", "1", "--iterations", "3", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["channels"] == ["a"] and len(r["preprocessing"]["scale"]) == 1


def test_resume_goes_on_from_a_previous_result(demos, tmp_path, capsys):
    first, second = tmp_path / "a.json", tmp_path / "b.json"
    common = ["--chains", "2", "--iterations", "4", "--workers", "1"]
    assert main(["segment", *map(str, demos), *common, "--out", str(first)]) == 0
    assert main(["segment", *map(str, demos), *common, "--resume", str(first), "--out", str(second)]) == 0
    r = json.loads(second.read_text())
    assert [c["iterations_done"] for c in r["chains"]] == [8, 8]
    _expect_error(tmp_path, capsys, demos[:1], "--resume", str(first), needles=("--resume", "other files"))
