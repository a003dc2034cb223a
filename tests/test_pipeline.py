from __future__ import annotations

import json

import numpy as np
import pytest

from depthkit.camera import Intrinsics
from depthkit.errors import UsageError
from depthkit.frame import Frame
from depthkit.pipeline import Pipeline


def small_frame() -> Frame:
    rgb = np.full((20, 30, 3), 128, np.uint8)
    sparse = np.zeros((20, 30), np.float32)
    sparse[2, 3], sparse[15, 25], sparse[10, 4], sparse[3, 27] = 1.0, 2.0, 1.5, 1.2
    return Frame(rgb=rgb, sparse=sparse, intrinsics=Intrinsics(30.0, 30.0, 14.5, 9.5, 30, 20))


def test_list_and_mapping_forms(tmp_path) -> None:
    a = tmp_path / "a.yaml"
    a.write_text("- {stage: predict, plugin: linear}\n")
    b = tmp_path / "b.json"
    b.write_text(json.dumps({"inputs": {"rgb": "x/rgb.png"}, "stages": [{"type": "predict.linear"}]}))
    pa, pb = Pipeline.from_file(a), Pipeline.from_file(b)
    assert pa.to_data() == pb.to_data() == [{"stage": "predict", "plugin": "linear", "params": {}}]
    assert pb.inputs["rgb"] == str((tmp_path / "x" / "rgb.png").resolve())


def test_overrides() -> None:
    pipe = Pipeline.from_data([{"stage": "segment", "plugin": "felzenszwalb"},
                               {"stage": "predict", "plugin": "linear"}])
    pipe.apply_overrides(["segment.scale=300", "predict=nearest"])
    assert pipe.stages[0].params == {"scale": 300}
    assert pipe.stages[1].plugin == "nearest"
    with pytest.raises(UsageError, match="no 'deform' stage"):
        pipe.apply_overrides(["deform.iterations=3"])
    with pytest.raises(UsageError, match="expected STAGE.PARAM=VALUE"):
        pipe.apply_overrides(["deform.iterations"])


def test_validation_checks_field_flow() -> None:
    pipe = Pipeline.from_data([{"stage": "edge", "plugin": "canny"}])
    with pytest.raises(UsageError, match=r"stage 1 \(edge.canny\) requires labels"):
        pipe.validate()
    ok = Pipeline.from_data([{"stage": "segment", "plugin": "felzenszwalb"}, {"stage": "edge", "plugin": "canny"},
                             {"stage": "predict", "plugin": "linear"}])
    assert [p.qualified_name() for p in ok.validate()] == ["segment.felzenszwalb", "edge.canny", "predict.linear"]


def test_run_records_timings_and_provides_fields() -> None:
    frame = small_frame()
    pipe = Pipeline.from_data([{"stage": "predict", "plugin": "linear"}])
    pipe.run(frame)
    assert frame.depth_pred is not None and frame.depth_pred.shape == (20, 30)
    assert "predict.linear" in frame.log["seconds"]
    # the samples are reproduced exactly
    v, u = np.nonzero(frame.sparse)
    assert np.allclose(frame.depth_pred[v, u], frame.sparse[v, u])


@pytest.mark.parametrize("value", [".nan", ".inf", "-.inf"])
def test_float_parameters_must_be_finite(value) -> None:
    import yaml

    from depthkit.errors import UsageError

    pipe = Pipeline.from_data([{"stage": "predict", "plugin": "guided", "params": {"spacing": yaml.safe_load(value)}}])
    with pytest.raises(UsageError, match="spacing' must be a finite number"):
        pipe.build()


def test_data_free_plugin_checks_run_at_build(tmp_path) -> None:
    from depthkit.errors import UsageError

    labels = Pipeline.from_data([{"stage": "segment", "plugin": "labels"}])
    with pytest.raises(UsageError, match="segment.labels: needs a label image: give --labels"):
        labels.build()
    labels.build({"rgb", "sparse", "intrinsics", "gt_labels"})
    missing = Pipeline.from_data([{"stage": "segment", "plugin": "labels",
                                   "params": {"path": str(tmp_path / "no.png")}}])
    with pytest.raises(UsageError, match="parameter 'path': file .*no.png not found"):
        missing.build()


@pytest.mark.parametrize("text,needle", [
    ("inputs: {rgb: 5}\nstages: [{type: predict.linear}]\n", "input 'rgb' must be a file path \\(text\\), got 5"),
    ("inputs: {gt: null}\nstages: [{type: predict.linear}]\n", "input 'gt' must be a file path"),
    ("inputs: {sparse_scale: [1]}\nstages: [{type: predict.linear}]\n", "input 'sparse_scale' must be a number"),
    ("- {stage: predict, plugin: linear, params: {1: 2}}\n", "parameter names are text, got 1"),
    ("- {stage: predict, plugin: linear, params: {null: 2}}\n", "parameter names are text, got None"),
    ("- {stage: 5, plugin: linear}\n", "'stage' must be a name \\(text\\), got 5"),
    ("- {stage: predict, plugin: guided, params: {spacing: 1.0, spacing: 5.0}}\n", "duplicate key 'spacing'"),
    ("- {stage: predict, plugin: linear, robust: [" + ",".join(["x"] * 5000) + "]}\n",
     "must be a bool, got \\['x', 'x', 'x', 'x', ...\\]$"),
])
def test_malformed_pipeline_entries_are_one_usage_error(tmp_path, text, needle) -> None:
    """These were TypeErrors ('internal error'), a silently kept last duplicate, or a 5000-item message."""
    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(UsageError, match=needle):
        Pipeline.from_file(path).validate()


def test_bom_json_pipeline_and_alias_bomb_in_a_parameter(tmp_path) -> None:
    bom = tmp_path / "p.json"
    bom.write_bytes(b'\xef\xbb\xbf[{"stage": "predict", "plugin": "linear"}]')  # was "Unexpected UTF-8 BOM"
    assert Pipeline.from_file(bom).to_data()[0]["plugin"] == "linear"
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("name:\n  - &a [x,x,x,x,x,x,x,x,x]\n" + "".join(
        f"  - &{c} [" + ",".join([f"*{p}"] * 9) + "]\n" for p, c in zip("abcdefgh", "bcdefghi", strict=True))
        + "stages: [{stage: predict, plugin: linear, robust: *i}]\n")
    with pytest.raises(UsageError, match="holds more than 1000000 values"):  # printing the value never finished
        Pipeline.from_file(bomb)
    pipe = Pipeline.from_data([{"stage": "predict", "plugin": "linear"}])
    with pytest.raises(UsageError, match="holds more than 1000000 values"):
        pipe.apply_overrides(["predict.robust=[&a [1,1,1,1,1,1,1,1,1,1], &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a], "
                              "&c [*b,*b,*b,*b,*b,*b,*b,*b,*b,*b], &d [*c,*c,*c,*c,*c,*c,*c,*c,*c,*c], "
                              "&e [*d,*d,*d,*d,*d,*d,*d,*d,*d,*d], &f [*e,*e,*e,*e,*e,*e,*e,*e,*e,*e], "
                              "&g [*f,*f,*f,*f,*f,*f,*f,*f,*f,*f]]"])


def test_a_file_parameter_that_is_a_folder_is_refused_at_validate(tmp_path) -> None:
    with pytest.raises(UsageError, match="parameter 'path': .* is a folder, not a file"):
        Pipeline.from_data([{"stage": "predict", "plugin": "file", "params": {"path": str(tmp_path)}}]).build()


def test_a_stage_file_is_checked_before_the_first_stage_runs(tmp_path) -> None:
    """predict.file with a wrongly sized prediction fails before segment.felzenszwalb ran (no progress line, no
    work): `Plugin.check_frame` of every stage runs first."""
    np.save(tmp_path / "small.npy", np.ones((3, 3), np.float32))
    pipe = Pipeline.from_data([{"stage": "segment", "plugin": "felzenszwalb"},
                               {"stage": "predict", "plugin": "file", "params": {"path": str(tmp_path / "small.npy")}}])
    f = small_frame()
    from depthkit.errors import DataError

    with pytest.raises(DataError, match="small.npy is 3x3, the image is 30x20"):
        pipe.run(f)
    assert f.labels is None and not f.log.get("seconds")
    good = tmp_path / "good.npy"
    np.save(good, np.full((20, 30), 2.0, np.float32))
    out = Pipeline.from_data([{"stage": "predict", "plugin": "file", "params": {"path": str(good)}}]).run(small_frame())
    assert float(out.depth_pred.mean()) == pytest.approx(2.0)


def test_stage_prints_go_to_stderr_per_thread(capsys) -> None:
    """Pipeline.run moves what its own thread prints to stderr; runs in threads that end in another order than they
    began leave sys.stdout as it was, and another thread's prints (a command's results) stay on stdout."""
    import sys
    import threading

    from depthkit.pipeline import stages_print_to_stderr

    original = sys.stdout
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()

    def a() -> None:
        with stages_print_to_stderr():
            print("stage A")
            a_in.set()
            b_in.wait(5)
        a_out.set()

    def b() -> None:
        a_in.wait(5)
        with stages_print_to_stderr():
            b_in.set()
            a_out.wait(5)
            print("stage B")
            print_from_main.set()
            main_done.wait(5)

    print_from_main, main_done = threading.Event(), threading.Event()
    threads = [threading.Thread(target=a), threading.Thread(target=b)]
    for t in threads:
        t.start()
    print_from_main.wait(5)
    print("result")  # the main thread, while B still runs its stages
    main_done.set()
    for t in threads:
        t.join(5)
    assert sys.stdout is original
    out, err = capsys.readouterr()
    assert out == "result\n"
    assert err == "stage A\nstage B\n"
    pipe = Pipeline.from_data([{"stage": "predict", "plugin": "linear"}])
    pipe.run(small_frame())
    assert sys.stdout is original
