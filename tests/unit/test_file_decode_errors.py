"""Every text file a command reads names itself when it is not UTF-8 or not JSON: `plan --objects`, `segment`'s
CSV inputs and --resume, a demonstration's JSON and CSV (`learn`), and `library import`'s manifest and files.
Python alone says "'utf-8' codec can't decode byte 0xff in position 28", naming no file."""

import pytest

from controller.cli import main
from learning.library import export_library
from learning.textfiles import read_json, read_text
from synthetic_tasks import write_demos
from test_library import content


def one_line_error(capsys, argv, *needles):
    capsys.readouterr()
    assert main([str(a) for a in argv]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wmra: error:"), lines
    assert "codec" not in lines[0] and all(n in lines[0] for n in needles), lines
    return lines[0]


def put_bad_byte(path, line):
    """Overwrite the first character of `line` (1-based) with 0xff; returns its offset in the file."""
    data = path.read_bytes()
    offset = sum(len(row) for row in data.splitlines(keepends=True)[:line - 1])
    path.write_bytes(data[:offset] + b"\xff" + data[offset + 1:])
    return offset


def csv_file(path, rows=600):
    # longer than one 8 KiB read, so that a bad byte late in the file is past the first chunk a reader decodes
    path.write_text("t,a,b\n" + "".join(f"{0.1 * i:.1f},{i % 7}.25,{i % 5}.5\n" for i in range(rows)))
    return path


def test_read_text_names_the_file_line_and_offset_and_translates_newlines_as_open_does(tmp_path):
    f = tmp_path / "x.json"
    f.write_bytes(b'{"a": 1,\n "b": "\xff"}\n')
    with pytest.raises(ValueError, match=rf"^{f}: line 2: not UTF-8 text \(byte 0xff at offset 16: invalid start"):
        read_text(f)
    f.write_bytes(b'{"a": 1,\r\n "b": }')
    with pytest.raises(ValueError, match=rf"^{f}: line 2, column 7: not valid JSON: Expecting value$"):
        read_json(f)
    # a stored demonstration is the text `Path.read_text` gave (its checksum too): newlines translated alike
    f.write_bytes(b"t,x\r\n0,1\r2,3\n")
    assert read_text(f) == f.read_text(encoding="utf-8") == "t,x\n0,1\n2,3\n"
    assert read_text(f, newline="") == "t,x\r\n0,1\r2,3\n"


def test_plan_objects_not_utf8_or_not_json(tmp_path, capsys):
    objects = tmp_path / "objects.json"
    objects.write_text('{"bottle": [0.4, 0, 0.05, 0, 0, 0, 1],\n "cup": [0.3, 0.3, 0.05, 0, 0, 0, 1]}\n')
    offset = put_bad_byte(objects, 2)
    out = tmp_path / "plan.csv"
    argv = ["plan", "place", "--objects", objects, "--library", tmp_path / "lib.sqlite", "--out", out]
    one_line_error(capsys, argv, f"{objects}: line 2: not UTF-8 text (byte 0xff at offset {offset}")
    objects.write_text('{"bottle": [0.4, 0, 0.05, 0, 0, 0, 1],\n "cup": }')
    one_line_error(capsys, argv, f"{objects}: line 2, column 9: not valid JSON")
    assert not out.exists()


def test_segment_input_and_resume_not_utf8(tmp_path, capsys):
    good, bad = csv_file(tmp_path / "good.csv"), csv_file(tmp_path / "bad.csv")
    put_bad_byte(bad, 500)
    out = tmp_path / "result.json"
    one_line_error(capsys, ["segment", good, bad, "--out", out], f"{bad}: line 500: not UTF-8 text (byte 0xff")
    resume = tmp_path / "resume.json"
    resume.write_text('{"chains": [],\n"files": []}\n')
    put_bad_byte(resume, 2)
    one_line_error(capsys, ["segment", good, "--resume", resume, "--out", out],
                   f"--resume {resume}: line 2: not UTF-8 text (byte 0xff")
    assert not out.exists()


@pytest.mark.parametrize("suffix, line", [(".json", 3), (".csv", 1), (".csv", 200)])
def test_learn_demonstration_not_utf8(tmp_path, capsys, suffix, line):
    demos = write_demos(tmp_path / "demos", per_location=1)
    bad = demos[1].with_suffix(suffix)
    put_bad_byte(bad, line)
    lib = tmp_path / "lib.sqlite"
    one_line_error(capsys, ["learn", tmp_path / "demos", "--library", lib],
                   f"{bad}: line {line}: not UTF-8 text (byte 0xff")
    assert not lib.exists()


@pytest.mark.parametrize("name", ["library.json", "demonstrations/demo_00.csv", "demonstrations/demo_00.json"])
def test_library_import_file_not_utf8(tmp_path, capsys, name):
    export = export_library(content(), tmp_path / "export")
    bad = export / name
    put_bad_byte(bad, 2 if name.endswith(".csv") else 1)
    lib = tmp_path / "lib.sqlite"
    one_line_error(capsys, ["library", "import", export, lib], f"{bad}", "not UTF-8 text (byte 0xff")
    assert not lib.exists()


def test_library_import_manifest_not_json(tmp_path, capsys):
    export = export_library(content(), tmp_path / "export")
    manifest = export / "library.json"
    manifest.write_text('{\n  "format": }\n')
    one_line_error(capsys, ["library", "import", export, tmp_path / "lib.sqlite"],
                   f"{manifest}: line 2, column 13: not valid JSON: Expecting value")
