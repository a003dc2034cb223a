import json

import numpy as np
import pytest
from stage_frames import make_frame

from depthkit.errors import DataError, UsageError
from depthkit.io.images import write_png
from depthkit.registry import get


def _classes():
    c = np.zeros((20, 30), np.uint16)
    c[2:8, 2:8] = 4      # chair, one component
    c[12:18, 2:8] = 4    # chair, a second component
    c[:, 20:] = 12       # wall
    return c


def test_reads_png_with_names_and_components(tmp_path):
    path = write_png(tmp_path / "lab.png", _classes())
    f = make_frame((20, 30))
    get("segment", "labels")(path=str(path), names={4: "chair", 12: "wall"})(f)
    assert sorted(np.unique(f.labels).tolist()) == [0, 4, 12]
    assert f.label_names == {4: "chair", 12: "wall"}
    g = make_frame((20, 30))
    (tmp_path / "names.json").write_text(json.dumps({"label13": {"classes": {"4": "chair", "12": "wall"}}}))
    get("segment", "labels")(path=str(path), components=True, names_file=str(tmp_path / "names.json"))(g)
    ids = [i for i in np.unique(g.labels) if i > 0]
    assert len(ids) == 3
    assert sorted(g.label_names.values()) == ["chair", "chair", "wall"]
    assert g.labels[3, 3] != g.labels[13, 3]
    assert g.aux["label_classes"][int(g.labels[3, 3])] == 4


def test_uses_dataset_gt_labels_and_names_without_path():
    f = make_frame((20, 30), gt_labels=_classes().astype(np.int32))
    f.aux["gt_label_names"] = {4: "chair", 12: "wall", 5: "floor"}
    get("segment", "labels")(components=True)(f)
    assert set(f.label_names.values()) == {"chair", "wall"}
    assert f.labels.max() == 3


def test_bad_inputs_are_one_line_errors(tmp_path):
    with pytest.raises(DataError, match="no 'path'"):
        get("segment", "labels")()(make_frame((20, 30)))
    small = write_png(tmp_path / "small.png", np.zeros((10, 10), np.uint8))
    with pytest.raises(DataError, match="10x10"):
        get("segment", "labels")(path=str(small))(make_frame((20, 30)))
    rgb = write_png(tmp_path / "rgb.png", np.zeros((20, 30, 3), np.uint8))
    with pytest.raises(DataError, match="single-channel"):
        get("segment", "labels")(path=str(rgb))(make_frame((20, 30)))
    with pytest.raises(DataError, match="not found"):
        get("segment", "labels")(path=str(tmp_path / "missing.png"))(make_frame((20, 30)))
    ok = write_png(tmp_path / "ok.png", _classes())
    with pytest.raises(UsageError, match="not an integer"):
        get("segment", "labels")(path=str(ok), names={"chair": 4})(make_frame((20, 30)))


def test_real_nyu_label_file(nyu_dir):
    from depthkit.datasets import open_dataset

    s = open_dataset(nyu_dir, limit=1)[0]
    f = s.to_frame(samples=50, seed=0)
    get("segment", "labels")(components=True, min_size=20)(f)
    assert f.labels.shape == (228, 304) and f.labels.max() > 5
    assert set(f.label_names.values()) <= set(s.label_names.values())


@pytest.mark.parametrize("names,needle", [({True: "floor"}, "class id True is not an integer"),
                                          ({1.5: "floor"}, "class id 1.5 is not an integer"),
                                          ({-1: "floor"}, "class id -1 is negative")])
def test_label_name_ids_that_are_no_class_are_refused(names, needle):
    """true was class 1, 1.5 was class 1 and -1 a name no label can have: all silently accepted before."""
    from depthkit.pipeline import Pipeline

    with pytest.raises(UsageError, match=needle):
        Pipeline.from_data([{"stage": "segment", "plugin": "labels", "params": {"names": names}},
                            {"stage": "predict", "plugin": "per-object"}]).build({"gt_labels"})


def test_a_bad_names_file_or_label_image_is_refused_before_any_stage(tmp_path):
    from depthkit.pipeline import Pipeline

    bad = tmp_path / "names.json"
    bad.write_text("{not json")
    ok = write_png(tmp_path / "ok.png", _classes())
    for params, needle in (({"path": str(ok), "names_file": str(bad)}, "not a readable JSON file"),
                           ({"path": str(tmp_path / "names.json")}, "not a readable label image")):
        f = make_frame((20, 30))
        with pytest.raises(DataError, match=needle):
            Pipeline.from_data([{"stage": "segment", "plugin": "felzenszwalb"},
                                {"stage": "segment", "plugin": "labels", "params": params},
                                {"stage": "predict", "plugin": "per-object"}]).run(f)
        assert f.labels is None  # the first stage never ran
