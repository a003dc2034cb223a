from __future__ import annotations

import json

import numpy as np
import pytest

from depthkit.errors import DataError
from depthkit.io.points import read_points, read_sparse, write_points_csv


def test_csv_and_json_forms_agree(tmp_path) -> None:
    (tmp_path / "a.csv").write_text("u,v,depth\n1,2,3.5\n4.4,0,1.25\n")
    (tmp_path / "b.json").write_text(json.dumps([[1, 2, 3.5], [4.4, 0, 1.25]]))
    (tmp_path / "c.json").write_text(json.dumps({"points": [{"u": 1, "v": 2, "depth": 3.5}, {"u": 4.4, "v": 0, "depth": 1.25}]}))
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
