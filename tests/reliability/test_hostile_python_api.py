"""The public Python API beyond `depthkit.complete`'s arrays: samplers, noise seeds, Pipeline, the registry,
Intrinsics, datasets, metrics and `Completion.save`, called with the wrong kinds and values a user really passes.
Each is one UsageError/DataError naming the argument (never a numpy/Python internal exception, never a silent
wrong result), and the caller's objects stay as they were."""
from __future__ import annotations

import numpy as np
import pytest
from api_frame import GT, LIN, RGB, SP, H, K, W
from api_frame import U as _U

from depthkit.camera import Intrinsics
from depthkit.errors import DataError, UsageError
from depthkit.noise import apply_noise
from depthkit.sampling import draw_samples, sample_keypoints, sample_lidar, sample_sparse


# -- samplers ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("kw", "error", "match"), [
    ({"n": 2.5}, UsageError, r"^samples: expected a positive integer, got 2.5$"),  # was numpy's TypeError
    ({"n": "5"}, UsageError, r"^samples: expected a positive integer, got '5'$"),  # was '<=' TypeError
    ({"n": True}, UsageError, r"^samples: expected a positive integer, got True$"),
    ({"n": None}, UsageError, r"^samples: expected a positive integer, got None$"),
    ({"seed": -1}, UsageError, r"^seed: expected an integer ≥ 0, got -1$"),  # was numpy's ValueError
    ({"seed": 1.5}, UsageError, r"^seed: expected an integer ≥ 0, got 1.5$"),  # was SeedSequence's TypeError
    ({"seed": None}, UsageError, r"^seed: expected an integer ≥ 0, got None$"),  # was fresh entropy: not seeded
    ({"seed": True}, UsageError, r"^seed: expected an integer ≥ 0, got True$"),
    ({"valid": np.ones((3, 3))}, UsageError, r"^valid: expected an H×W mask .* 32x24, got shape \(3, 3\)$"),
    ({"valid": "x"}, UsageError, r"^valid: expected an H×W mask .*, got str$"),  # was every pixel valid
    ({"gt": "depth.png"}, DataError, r"^sampling: expected an H×W ground-truth array of metres, got str"),
])
def test_sample_sparse_checks_its_arguments(kw, error, match) -> None:
    args = {"gt": GT, "n": 5, **kw}
    with pytest.raises(error, match=match):
        sample_sparse(args.pop("gt"), args.pop("n"), **args)


def test_sample_sparse_numpy_counts_and_seeds_are_the_int_ones() -> None:
    ref = sample_sparse(GT, 5, seed=7)
    assert np.array_equal(sample_sparse(GT, np.int64(5), seed=np.uint64(7)), ref)
    assert np.array_equal(sample_sparse(GT.tolist(), 5, seed=7), ref)
    assert np.array_equal(sample_sparse(GT, 5, seed=2**70), sample_sparse(GT, 5, seed=2**70))


def test_draw_samples_refuses_bad_seeds_and_intrinsics() -> None:
    for sampler in ("random", "dataset", "lidar"):  # were numpy's "expected non-negative integer"
        with pytest.raises(UsageError, match=r"^seed: expected an integer ≥ 0, got -3$"):
            draw_samples(sampler, GT, rgb=RGB, intrinsics=K, given=SP, samples=5, seed=-3)
    by_k = sample_lidar(GT, K, beams=8)
    assert np.array_equal(sample_lidar(GT, K.matrix, beams=8), by_k)  # a 3x3 K: was AttributeError 'width'
    assert np.array_equal(sample_lidar(GT, K.to_dict(), beams=8), by_k)
    with pytest.raises(DataError, match="^x: intrinsics file not found"):
        sample_lidar(GT, "x")
    with pytest.raises(UsageError, match=r"^elevation: expected \(LOW, HIGH\) degrees, got 'x'$"):  # was float('x')
        sample_lidar(GT, K, elevation="x")


@pytest.mark.parametrize(("rgb", "error", "match"), [
    ("rgb.png", UsageError, "^rgb: expected an H×W×3 uint8 image array, got str$"),  # was IndexError
    (None, UsageError, "^rgb: expected an H×W×3 uint8 image array, got NoneType$"),
    (RGB / 255.0, DataError, r"^rgb: expected an H×W×3 uint8 image array, got shape \(24, 32, 3\) of dtype float64$"),
])
def test_sample_keypoints_checks_the_image(rgb, error, match) -> None:  # float 0..1 was cast to 0: "no corner"
    with pytest.raises(error, match=match):
        sample_keypoints(rgb, GT, 5)


def test_sample_keypoints_checks_seed_and_mask() -> None:
    with pytest.raises(UsageError, match=r"^seed: expected an integer ≥ 0, got 'a'$"):
        sample_keypoints(RGB, GT, 5, seed="a")
    with pytest.raises(UsageError, match=r"^valid: expected an H×W mask"):  # was a broadcast ValueError
        sample_keypoints(RGB, GT, 5, valid=np.ones((2, 2)))


# -- noise seeds ---------------------------------------------------------------------------------------------------
def test_noise_seeds_beyond_32_bits_and_negative_ones_draw_their_own_noise() -> None:
    def noisy(seed):
        return apply_noise(SP, "relative:0.1", seed=seed)

    assert not np.array_equal(noisy(1), noisy(2**32 + 1))  # were equal: the seed was cut to its low 32 bits
    assert not np.array_equal(noisy(-1), noisy(2**32 - 1))
    assert not np.array_equal(noisy(2**32), noisy(0))
    assert np.array_equal(noisy(2**70), noisy(2**70)) and np.array_equal(noisy(-5), noisy(-5))
    assert np.array_equal(noisy(np.int64(4)), noisy(4))


def test_dataset_seeds_of_64_bits_and_more_are_distinct() -> None:
    from depthkit.datasets.base import sample_seed

    assert sample_seed(2**64, "f") != sample_seed(0, "f")  # was equal: cut to the low 64 bits
    assert sample_seed(np.int64(5), "f") == sample_seed(5, "f")


# -- Pipeline ------------------------------------------------------------------------------------------------------
def _pipe():
    from depthkit.pipeline import Pipeline

    return Pipeline.from_data(LIN)


@pytest.mark.parametrize(("overrides", "match"), [
    ("predict.robust=false", r"^overrides: .* got str \(pass \['predict.robust=false'\]\)$"),  # was "--set 'p'"
    ({"predict.robust": False}, r"^overrides: .* got dict \(pass \['predict.robust=False'\]\)$"),
    ([5], r"^overrides: expected 'STAGE.PARAM=VALUE' or 'STAGE=PLUGIN' texts, got int 5$"),  # was a TypeError
    (None, r"^overrides: .* got NoneType$"),
])
def test_apply_overrides_refuses_what_is_no_list_of_texts(overrides, match) -> None:
    with pytest.raises(UsageError, match=match):
        _pipe().apply_overrides(overrides)


def test_a_refused_override_leaves_the_pipeline_as_it_was() -> None:
    pipe = _pipe()
    with pytest.raises(UsageError, match="no 'segment' stage"):
        pipe.apply_overrides(["predict=nearest", "predict.robust=false", "segment.scale=1"])
    assert pipe.to_data() == [{"stage": "predict", "plugin": "linear", "params": {}}]  # was predict.nearest


def test_pipeline_constructors_check_their_kinds() -> None:
    from depthkit.pipeline import Pipeline, StageSpec

    with pytest.raises(UsageError, match=r"^Pipeline: stages must be a list of StageSpec, got a list holding dict "
                                         r"\(.*Pipeline.from_data\)$"):  # was AttributeError 'stage' at build
        Pipeline(LIN)
    with pytest.raises(UsageError, match="^Pipeline: stages must be a list of StageSpec, got str"):
        Pipeline("nyu")
    with pytest.raises(UsageError, match="^StageSpec: 'stage' must be a name \\(text\\), got 5$"):
        StageSpec(5, "linear")
    with pytest.raises(UsageError, match="^StageSpec predict.linear: 'params' must be a dict .*, got list$"):
        StageSpec("predict", "linear", [1])
    assert Pipeline([StageSpec("predict", "linear", None)]).build()  # params None: was "** must be a mapping"


def test_from_file_path_kinds() -> None:
    from depthkit.pipeline import Pipeline

    assert Pipeline.from_file(b"nyu").to_data() == Pipeline.from_file("nyu").to_data()  # bytes: was a TypeError
    for bad in (None, 3):
        with pytest.raises(UsageError, match="^pipeline: expected a pipeline file path or a shipped pipeline's name"):
            Pipeline.from_file(bad)


def test_build_and_run_check_their_arguments() -> None:
    from depthkit.frame import Frame

    with pytest.raises(UsageError, match=r"^available: expected frame field names .*, got 'gt'$"):  # was set('gt')
        _pipe().build("gt")
    with pytest.raises(UsageError, match="^available: .*, got None$"):
        _pipe().build(None)
    with pytest.raises(UsageError, match=r"^frame: expected a depthkit.frame.Frame, got dict"):  # AttributeError
        _pipe().run({"rgb": RGB})
    frame = Frame(rgb=RGB, sparse=SP, intrinsics=K)
    with pytest.raises(UsageError, match="^plugins: expected the list of plugins Pipeline.build returns, got str$"):
        _pipe().run(frame, "predict.linear")
    with pytest.raises(UsageError, match="^progress: expected True or False, got 'no'$"):  # printed every stage
        _pipe().run(frame, progress="no")


def test_run_refuses_plugins_of_stages_changed_after_build() -> None:
    from depthkit.frame import Frame

    pipe = _pipe()
    plugins = pipe.build()
    other = Frame(rgb=RGB[:12, :16].copy(), sparse=SP[:12, :16].copy(), intrinsics=K.cropped(0, 0, 16, 12))
    assert pipe.run(other, plugins).depth_pred.shape == (12, 16)  # plugins built once serve frames of any size
    pipe.stages[0].plugin = "nearest"
    frame = Frame(rgb=RGB, sparse=SP, intrinsics=K)
    with pytest.raises(UsageError, match=r"^<pipeline>: plugin predict.linear \(with these parameters\) is no stage "
                                         r"of this pipeline now \(stages: predict.nearest\); the pipeline changed "
                                         "after build: build it again$"):  # linear ran, recorded as predict.nearest
        pipe.run(frame, plugins)
    assert frame.depth_pred is None
    pipe.stages[0].plugin = "linear"
    pipe.stages[0].params = {"robust": False}
    with pytest.raises(UsageError, match="is no stage of this pipeline now"):  # the same plugin, other parameters
        pipe.run(frame, plugins)


# -- registry ------------------------------------------------------------------------------------------------------
def test_registry_lookups_refuse_what_is_no_name() -> None:
    from depthkit.registry import get, list_plugins, registry

    for name in (None, 5):  # were difflib's TypeErrors
        with pytest.raises(UsageError, match=r"^plugin name: expected the name of a predict plugin \(text\), got "
                                             r".*; installed: .*\blinear\b"):
            get("predict", name)
    with pytest.raises(UsageError, match=r"^stage: expected a stage name \(text\), got \['predict'\]; stages: "):
        registry(["predict"])  # was "unhashable type: 'list'"
    with pytest.raises(UsageError, match="^pattern: expected a shell wildcard .*, got 5$"):  # was fnmatch's
        list_plugins(5)
    assert ["linear"] not in registry("predict") and 5 not in registry("predict")


def test_one_plugin_class_is_one_stages_plugin() -> None:
    from depthkit.plugin import Plugin
    from depthkit.registry import REGISTRIES, register

    class Twice(Plugin):
        name = "hostile-twice"
        provides = ("depth_pred",)

    register("predict")(Twice)
    try:
        with pytest.raises(ValueError, match="^Twice is registered as a predict plugin already"):
            register("edge")(Twice)  # was accepted: Twice.stage became 'edge' while predict's registry held it
        assert Twice.stage == "predict" and "hostile-twice" not in REGISTRIES["edge"]._plugins
        assert register("predict")(Twice) is Twice  # the same class again (a re-import) stays fine
        with pytest.raises(ValueError, match=r"^unknown stage kind \['predict'\]"):  # was "unhashable type"
            register(["predict"])
    finally:
        REGISTRIES["predict"]._plugins.pop("hostile-twice", None)


# -- Intrinsics ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("factor", ["2", float("nan"), float("inf"), 0, -1, True, None])
def test_scaled_refuses_a_factor_that_is_no_positive_number(factor) -> None:  # were TypeError/ValueError/Overflow
    with pytest.raises(UsageError, match=r"^factor: expected a positive finite number, got "):
        K.scaled(factor)


def test_cropped_takes_whole_pixels_only() -> None:
    with pytest.raises(UsageError, match=r"^width: expected a whole number of pixels, got 10.7$"):  # was cut to 10
        K.cropped(0, 0, 10.7, 10)
    with pytest.raises(UsageError, match=r"^x0: expected a whole number of pixels, got 'a'$"):  # was a TypeError
        K.cropped("a", 0, 10, 10)
    assert K.cropped(np.int64(2), 1, np.int32(20), 20) == Intrinsics(40.0, 40.0, 13.5, 10.5, 20, 20)
    assert K.scaled(np.float32(0.5)) == K.scaled(0.5)


def test_intrinsics_readers_take_numpy_values_and_refuse_odd_paths(tmp_path) -> None:
    plain = {"fx": 40.0, "fy": 40.0, "cx": 15.5, "cy": 11.5, "width": W, "height": H}
    numpy = {k: (np.float32(v) if isinstance(v, float) else np.int64(v)) for k, v in plain.items()}
    assert Intrinsics.from_dict(numpy) == K  # was "field 'width' must be an integer, got np.int64(32)"
    import json

    (tmp_path / "k.json").write_text(json.dumps(plain))
    assert Intrinsics.from_json(bytes(tmp_path / "k.json")) == K  # a bytes path: was pathlib's TypeError
    with pytest.raises(UsageError, match="^path: expected an intrinsics JSON file path .*, got NoneType$"):
        Intrinsics.from_json(None)
    with pytest.raises(UsageError, match="^intrinsic: expected an open3d.camera.PinholeCameraIntrinsic, got dict$"):
        Intrinsics.from_open3d(plain)  # was AttributeError 'intrinsic_matrix'


# -- datasets ------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    from tiny_inputs import write_gradient_frames

    from depthkit.datasets import open_dataset

    return open_dataset(write_gradient_frames(tmp_path_factory.mktemp("ds") / "ds", 4))


def test_membership_and_sample_equality_are_bools(frames) -> None:
    sample = frames[0]
    assert "0001" in frames and "zz" not in frames and 1 not in frames  # was the ValueError of `==` on arrays
    assert sample in frames
    assert sample == sample and sample != frames[0]  # two loads are two samples: `==` was "truth value ambiguous"


def test_positions_of_subset_files_and_getitem(frames) -> None:
    assert frames[np.array(1)].name == "0001"  # a 0-d integer array: was "not ndarray"
    assert frames[::-2].names == ["0003", "0001"] and frames.subset(np.arange(2)).names == ["0000", "0001"]
    for call, match in ((lambda: frames.subset([9]), "^indices: frame position 9 is out of range for a dataset of 4 "
                                                     "frames$"),  # was list's IndexError
                        (lambda: frames.subset([1.7]), r"^indices: expected frame positions \(integers\), got 1.7$"),
                        (lambda: frames.subset("01"), "^indices: expected a list or range of frame positions, got "
                                                      "str$"),  # was frames 0 and 1
                        (lambda: frames.files(10), "^index: frame position 10 is out of range"),
                        (lambda: frames.files("a"), r"^index: expected frame positions \(integers\), got 'a'$"),
                        (lambda: frames.by_scene("s1"), r"^scenes: expected a list of scene ids, got str \(one scene: "
                                                        r"\['s1'\]\)$")):  # by letter: silently no frame
        with pytest.raises(UsageError, match=match):
            call()
    with pytest.raises(TypeError, match=r"not str \(a frame's name: ds\[ds.index\(name\)\]\)$"):
        frames["0000"]
    with pytest.raises(IndexError, match="^frame index -5 out of range for a dataset of 4 frames$"):
        frames[-5]


def test_open_dataset_names_a_mistyped_keyword(frames) -> None:
    from depthkit.datasets import open_dataset

    with pytest.raises(UsageError, match=r"^open_dataset: unknown keyword argument 'limt'; did you mean 'limit'\?"):
        open_dataset(frames.root, limt=2)  # was "limt: only apply to a COLMAP model"
    with pytest.raises(UsageError, match="^splat_radius: only apply to a COLMAP model"):
        open_dataset(frames.root, splat_radius=2)


# -- metrics -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("args", "match"), [
    (("pred.png", GT), r"^metrics: the prediction must be a depth array of metres, got str \(read a file"),  # float()
    ((GT > 2, GT), r"^metrics: the prediction must be a depth array of metres \(numbers\), got dtype bool$"),  # 0/1 m
    ((GT + 0j, GT), r"^metrics: .*, got dtype complex64$"),  # was a ComplexWarning and the real part
    ((GT, None), r"^metrics: the ground truth must be a depth array of metres \(numbers\), got dtype object$"),
])
def test_metrics_refuse_what_is_no_depth_array(args, match) -> None:
    from depthkit.metrics import compute_metrics, kitti_metrics

    for metric in (compute_metrics, kitti_metrics):
        with pytest.raises(DataError, match=match):
            metric(*args)


def test_metrics_mask_must_be_an_array_of_the_images_shape() -> None:
    from depthkit.metrics import compute_metrics

    pred = GT + 0.1
    with pytest.raises(DataError, match=r"^metrics: mask must be a boolean array of the ground truth's shape "
                                        r"\(24, 32\), got str$"):  # was every pixel kept
        compute_metrics(pred, GT, "left")
    with pytest.raises(DataError, match=r"got shape \(3, 3\) of dtype bool$"):  # was a broadcast ValueError
        compute_metrics(pred, GT, np.ones((3, 3), bool))
    assert compute_metrics(pred, GT, _U < 16) == compute_metrics(pred[:, :16], GT[:, :16])
    import torch

    assert compute_metrics(torch.tensor(pred), GT) == compute_metrics(pred, GT)


# -- Completion and Frame ------------------------------------------------------------------------------------------
def test_save_meshes_takes_true_or_false_and_a_frame_field_is_text(tmp_path) -> None:
    import depthkit

    r = depthkit.complete(RGB, SP, K, LIN)
    with pytest.raises(UsageError, match="^meshes: expected True or False, got 'no'$"):  # was true: meshes written
        r.save(tmp_path / "o", meshes="no")
    assert not (tmp_path / "o").exists()
    assert len(r.save(tmp_path / "o", meshes=np.bool_(False))) > 0
    with pytest.raises(UsageError, match="^field: expected a frame field name"):  # was getattr's TypeError
        r.frame.has(5)


# -- poses ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("poses", "stamps", "match"), [
    (np.zeros((3, 3)), None, r"^trajectory: poses must be N×4×4 .*, got shape \(3, 3\)$"),  # was reshape's ValueError
    ("poses.txt", None, "^trajectory: poses must be 4x4 matrices of numbers, got str$"),
    (np.full((2, 4, 4), np.nan), None, "^trajectory: pose 0 holds NaN or infinite values$"),  # was accepted
    ([np.eye(4)], ["a"], r"^trajectory: timestamps must be numbers \(seconds\)$"),
    ([np.eye(4)], [np.nan], "^trajectory: timestamps hold NaN or infinite values$"),  # written as 'nan'
])
def test_trajectory_checks_its_poses_and_timestamps(poses, stamps, match) -> None:
    from depthkit.poses import Trajectory

    with pytest.raises(DataError, match=match):
        Trajectory(poses, stamps)


def test_trajectory_files_refuse_odd_paths_and_non_rigid_poses(tmp_path) -> None:
    from depthkit.poses import Trajectory, ate, invert, quaternion_to_matrix, read_trajectory, write_trajectory

    with pytest.raises(UsageError, match=r"^path: expected a trajectory file path \(str or Path\), got NoneType$"):
        read_trajectory(None)  # was pathlib's TypeError
    traj = Trajectory(np.stack([np.eye(4)] * 2), [1.0, 2.0])
    written = write_trajectory(bytes(tmp_path / "t.txt"), traj)  # a bytes path: was pathlib's TypeError
    assert np.allclose(read_trajectory(written).poses, traj.poses)
    with pytest.raises(UsageError, match="^trajectory: expected a depthkit.poses.Trajectory, got ndarray"):
        write_trajectory(tmp_path / "a.txt", traj.poses)  # was AttributeError 'timestamps'
    for suffix in (".txt", ".log", ".json"):  # a non-rotation was written as a wrong quaternion / matrix
        with pytest.raises(DataError, match="^trajectory: pose 0: not a rigid transform"):
            write_trajectory(tmp_path / f"n{suffix}", Trajectory(np.full((1, 4, 4), 2.0)))
    assert not list(tmp_path.glob("n.*")) and not (tmp_path / "a.txt").exists()
    with pytest.raises(DataError, match=r"^pose: expected 4×4 matrices, got shape \(3, 3\)$"):  # was IndexError
        invert(np.eye(3))
    with pytest.raises(DataError, match=r"^ate: estimate: expected N×4×4 matrices, got shape \(3, 3\)$"):
        ate(np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(DataError, match=r"^quaternion: expected 4 numbers \(qx qy qz qw\), got shape \(3,\)$"):
        quaternion_to_matrix([0, 0, 1])  # was "not enough values to unpack"


def test_numpy_parameter_values_are_their_python_values() -> None:
    from depthkit.pipeline import Pipeline

    def built(**params):
        return Pipeline.from_data([{"stage": "predict", "plugin": "linear", "params": params}]).build()[0]

    for value in (np.bool_(False), np.array(False)):  # were "must be a bool" (np.int64 for an int was taken)
        plugin = built(robust=value)
        assert plugin.params_values == {"robust": False} and type(plugin.params_values["robust"]) is bool
    with pytest.raises(UsageError, match="^predict.linear: parameter 'robust' must be a bool, got 1$"):
        built(robust=np.int64(1))


def test_completion_checks_what_it_is_built_from() -> None:
    import depthkit

    r = depthkit.complete(RGB, SP, K, LIN)
    with pytest.raises(UsageError, match="^Completion: frame must be a depthkit.frame.Frame, got NoneType$"):
        depthkit.Completion(None, r.pipeline)  # was AttributeError 'result_depth'
    with pytest.raises(UsageError, match="^Completion: pipeline must be the depthkit.pipeline.Pipeline that ran, got "
                                         "list$"):  # was AttributeError 'resolved_data' in save()
        depthkit.Completion(r.frame, LIN)
    assert np.array_equal(depthkit.Completion(r.frame, r.pipeline).depth, r.depth)


@pytest.mark.parametrize(("kw", "match"), [
    ({"progress": "no"}, "^progress: expected True or False, got 'no'$"),  # was true: every stage printed
    ({"name": 5}, r"^name: expected the frame's name \(a non-empty text\), got 5$"),
    ({"name": None}, r"^name: expected the frame's name \(a non-empty text\), got None$"),
    ({"sparse_scale": 1000}, "^sparse_scale: only applies to a depth PNG file; sparse is an array, whose values are "
                             r"read as metres \(divide it by the scale first\), got sparse_scale=1000$"),  # ignored
    ({"gt": GT, "gt_scale": "nyu"}, "^gt_scale: only applies to a depth PNG file; gt is an array"),
    ({"deform": {"iterations": 3}}, r"^deform=\{'iterations': \.\.\.\}: the pipeline has no 'deform' stage "
                                    r"\(stages: predict.linear\)$"),  # was "--set 'deform.iterations=3': ..."
    ({"segment": "labels"}, "^segment='labels': the pipeline has no 'segment' stage"),
])
def test_complete_keywords_are_checked_and_named_as_keywords(kw, match) -> None:
    import depthkit

    with pytest.raises(UsageError, match=match):
        depthkit.complete(RGB, SP, K, LIN, **kw)


def test_complete_takes_a_bytes_pipeline_path() -> None:
    import depthkit

    by_name = depthkit.complete(RGB, SP, K, "nyu", predict="linear")
    assert np.array_equal(depthkit.complete(RGB, SP, K, b"nyu", predict="linear").depth, by_name.depth)  # "list"
