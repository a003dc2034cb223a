import numpy as np
from stage_frames import make_frame

from depthkit.frame import Frame
from depthkit.pipeline import Pipeline
from depthkit.registry import get
from depthkit.samplegen import default_intrinsics, render_object_room
from depthkit.sampling import sample_sparse


def test_names_travel_to_the_frame_and_log():
    k = default_intrinsics(160, 120)
    room = render_object_room(k, 18.0)
    frame = Frame(rgb=room["rgb"], sparse=sample_sparse(room["depth"], 250, seed=0), intrinsics=k)
    get("segment", "objects")()(frame)
    assert set(frame.label_names) == set(np.unique(frame.labels).tolist())
    assert "floor" in frame.label_names.values()
    log = frame.log["objects"]
    assert log["names"]["floor"] == 1 and log["segments"] == frame.labels.max()
    assert len(frame.aux["gravity"]) == 3


def test_depth_pred_of_an_earlier_stage_is_used():
    k = default_intrinsics(160, 120)
    room = render_object_room(k, 18.0)
    frame = Frame(rgb=room["rgb"], sparse=sample_sparse(room["depth"], 250, seed=0), intrinsics=k)
    frame.set_depth_pred(room["depth"])
    get("segment", "objects")()(frame)
    assert frame.log["objects"]["depth"] == "given"
    get("segment", "objects")(depth="guided")(frame)
    assert frame.log["objects"]["depth"] == "guided"


def test_fallback_prints_one_warning_line(capsys):
    frame = make_frame((30, 40), rgb=np.full((30, 40, 3), 90, np.uint8))
    get("segment", "objects")()(frame)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "segment.objects" in err[0] and "too few to estimate gravity" in err[0]
    assert set(frame.label_names.values()) == {"object"}
    assert "unnamed_because" in frame.log["objects"]


def test_parameters_are_checked():
    import pytest

    from depthkit.errors import UsageError

    with pytest.raises(UsageError, match="max_segments"):
        get("segment", "objects")(max_segments=0)


def test_nyu_objects_pipeline_validates(samples_dir):
    pipe = Pipeline.from_file(samples_dir / "nyu-objects.yaml")
    stages = [s.key for s in pipe.stages]
    assert stages[:3] == ["segment.felzenszwalb", "predict.guided", "segment.objects"]
    assert stages[-1] == "rasterize.raycast"
    pipe.validate()
