"""`wmra learn` after a learn that was killed while it created the library: the killed one's temporary library
and its SQLite journal are gone once the next learn has run (the real segmenter, a tiny budget, real files)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))
from synthetic_tasks import write_demos  # noqa: E402
from test_library_writers import killed_create  # noqa: E402

from controller.cli import main  # noqa: E402
from learning.library import read_library  # noqa: E402


def test_learn_removes_what_a_learn_killed_mid_write_left(tmp_path, capsys):
    lib = tmp_path / "lib.sqlite"
    pid = killed_create(lib)
    left = [f".lib.sqlite.tmp{pid}", f".lib.sqlite.tmp{pid}-journal"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".lib.sqlite.lock", *left]
    write_demos(tmp_path / "demos", per_location=1)
    capsys.readouterr()
    assert main(["learn", str(tmp_path / "demos"), "--library", str(lib), "--chains", "1", "--iterations", "20",
                 "--seed", "3", "--workers", "1"]) == 0
    assert f"removed {', '.join(left)}, left by a learn that was killed" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == [".lib.sqlite.lock", "demos", "lib.sqlite"]
    assert len(read_library(lib).demonstrations) == 3
