import numpy as np
import pytest
from stage_frames import make_frame

from depthkit.errors import DataError, UsageError
from depthkit.io.images import write_depth_png
from depthkit.registry import get


def test_npy_and_png_with_scale_and_name_placeholder(tmp_path, rng):
    depth = rng.uniform(0.5, 6.0, (24, 32)).astype(np.float32)
    np.save(tmp_path / "frame.npy", depth)
    f = make_frame((24, 32))
    get("predict", "file")(path=str(tmp_path / "{name}.npy"))(f)
    assert np.array_equal(f.depth_pred, depth)
    write_depth_png(tmp_path / "d.png", depth, scale=5000.0)
    get("predict", "file")(path=str(tmp_path / "d.png"), scale="tum")(f)
    assert np.abs(f.depth_pred - depth).max() <= 0.5 / 5000 + 1e-6


def test_holes_stay_or_fill(tmp_path):
    depth = np.full((24, 32), 2.0, np.float32)
    depth[:, :5] = 0
    np.save(tmp_path / "p.npy", depth)
    f = make_frame((24, 32))
    get("predict", "file")(path=str(tmp_path / "p.npy"))(f)
    assert (f.depth_pred == 0).sum() == 24 * 5
    get("predict", "file")(path=str(tmp_path / "p.npy"), fill=True)(f)
    assert np.all(f.depth_pred == 2.0)


def test_errors(tmp_path):
    np.save(tmp_path / "small.npy", np.ones((5, 5), np.float32))
    with pytest.raises(DataError, match="5x5"):
        get("predict", "file")(path=str(tmp_path / "small.npy"))(make_frame((24, 32)))
    with pytest.raises(UsageError, match="required"):
        get("predict", "file")()(make_frame())
    with pytest.raises(DataError, match="not found"):
        get("predict", "file")(path=str(tmp_path / "none.npy"))(make_frame())
    np.save(tmp_path / "nan.npy", np.full((24, 32), np.nan, np.float32))
    with pytest.raises(DataError, match="NaN"):
        get("predict", "file")(path=str(tmp_path / "nan.npy"))(make_frame((24, 32)))
