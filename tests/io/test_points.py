from __future__ import annotations

import json

import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.io.points import read_points, read_sparse, write_points_csv


def test_csv_and_json_forms_agree(tmp_path) -> None:
    (tmp_path / "a.csv").write_text("u,v,depth\n1,2,3.5\n4.4,0,1.25\n")
    (tmp_path / "b.json").write_text(json.dumps([[1, 2, 3.5], [4.4, 0, 1.25]]))
    (tmp_path / "c.json").write_text(json.dumps({"points": [{"u": 1, "v": 2, "depth": 3.5},
                                                            {"u": 4.4, "v": 0, "depth": 1.25}]}))
    maps = [read_sparse(tmp_path / n, (3, 6)) for n in ("a.csv", "b.json", "c.json")]
    for m in maps:
        assert m[2, 1] == 3.5 and m[0, 4] == 1.25 and int((m > 0).sum()) == 2


def test_round_trip(tmp_path) -> None:
    sparse = np.zeros((5, 7), np.float32)
    sparse[1, 2], sparse[4, 6] = 1.5, 2.25
    write_points_csv(tmp_path / "p.csv", sparse)
    assert np.allclose(read_sparse(tmp_path / "p.csv", (5, 7)), sparse)


@pytest.mark.parametrize("text,needle", [
    ("u,v,depth\n1,2\n", "line 2"),
    ("a,b,c\n1,2,3\n", "header"),
    ("u,v,depth\n1,2,-3\n", "positive"),
])
def test_bad_csv(tmp_path, text, needle) -> None:
    (tmp_path / "p.csv").write_text(text)
    with pytest.raises(DataError, match=needle):
        read_sparse(tmp_path / "p.csv", (5, 7))


def test_bad_json(tmp_path) -> None:
    (tmp_path / "p.json").write_text(json.dumps([[1, 2]]))
    with pytest.raises(DataError, match="point 1"):
        read_points(tmp_path / "p.json")


def test_csv_with_a_byte_order_mark(tmp_path) -> None:
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbfu,v,depth\r\n1,2,3.5\r\n")
    (tmp_path / "bom.json").write_bytes(b"\xef\xbb\xbf[[1, 2, 3.5]]")
    for name in ("bom.csv", "bom.json"):
        assert read_sparse(tmp_path / name, (3, 6))[2, 1] == 3.5


def test_duplicate_samples_are_averaged_and_counted(caplog) -> None:
    from depthkit.io.points import points_to_sparse

    stats: dict = {}
    m = points_to_sparse(np.array([[1, 1, 2.0], [1.2, 0.9, 4.0], [3, 0, 1.0], [1, 1, 6.0]]), (3, 5), "s.csv", stats)
    assert m[1, 1] == pytest.approx(4.0) and m[0, 3] == 1.0 and stats["duplicates"] == 2
    assert "2 point(s) fell on a pixel" in caplog.text


def test_bad_lines_are_named_by_their_line_number(tmp_path) -> None:
    (tmp_path / "p.csv").write_text("# SLAM export\nu,v,depth\n\n1,2,3\n1,2,x\n")
    with pytest.raises(DataError, match="line 5 "):
        read_points(tmp_path / "p.csv")
    (tmp_path / "huge.json").write_text("[[1, 2, " + "9" * 400 + "]]")
    with pytest.raises(DataError, match="too large"):
        read_points(tmp_path / "huge.json")


def test_depth_range_names_value_pixel_and_scale(tmp_path) -> None:
    (tmp_path / "far.csv").write_text("u,v,depth\n1,2,3\n4,1,1e30\n")
    with pytest.raises(DataError,
                       match=r"depth 1e\+30 m at pixel \(u=4, v=1\) is above --max-depth 1000 m \(point "
                             r"depths are metres\)"):
        read_sparse(tmp_path / "far.csv", (3, 6), max_depth=1000.0)
    assert read_sparse(tmp_path / "far.csv", (3, 6), max_depth=None)[1, 4] > 1e29
