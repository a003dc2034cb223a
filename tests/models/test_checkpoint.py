"""Self-describing checkpoints: round trip, and each bad file is a one-line DataError naming it."""
from __future__ import annotations

import pytest
import torch

import depthkit
from depthkit.errors import DataError
from depthkit.models.checkpoint import load_model, read_checkpoint, save_checkpoint
from depthkit.models.net import DepthCompletionNet

SPEC = {"name": "ednet", "variant": 32, "base_width": 4, "in_channels": 5, "residual": True,
        "normalisation": {"depth_scale": 8.0}}


@pytest.fixture
def saved(tmp_path):
    torch.manual_seed(0)
    model = DepthCompletionNet(SPEC)
    for p in model.parameters():
        p.data.normal_()
    path = save_checkpoint(tmp_path / "m.pt", model, epoch=3, metrics={"val_mae": 0.5})
    return model, path


def test_round_trip_restores_architecture_normalisation_and_weights(saved):
    model, path = saved
    loaded, info = load_model(path, expect="ednet")
    assert info["epoch"] == 3 and info["depthkit_version"] == depthkit.__version__
    assert loaded.spec == model.spec and loaded.depth_scale == 8.0 and loaded.uses_prior
    x, s, p = torch.rand(1, 3, 20, 30), torch.zeros(1, 1, 20, 30), torch.ones(1, 1, 20, 30)
    with torch.no_grad():
        assert torch.equal(model.eval()(x, s, p), loaded(x, s, p))


def _one_line_naming(err, path):
    msg = str(err.value)
    assert str(path) in msg and "\n" not in msg
    return msg


def test_wrong_architecture(saved):
    _, path = saved
    with pytest.raises(DataError) as err:
        load_model(path, expect="ma")
    assert "'ednet'" in _one_line_naming(err, path)


def test_corrupt_file(saved, tmp_path):
    _, path = saved
    bad = tmp_path / "bad.pt"
    bad.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(DataError) as err:
        read_checkpoint(bad)
    assert "corrupt" in _one_line_naming(err, bad)


def test_other_version_and_foreign_files(saved, tmp_path):
    _, path = saved
    data = torch.load(path, weights_only=True)
    data["depthkit_version"] = "9.3.0"
    old = tmp_path / "old.pt"
    torch.save(data, old)
    with pytest.raises(DataError) as err:
        read_checkpoint(old)
    assert "9.3.0" in _one_line_naming(err, old)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(2)}, foreign)
    with pytest.raises(DataError) as err:
        read_checkpoint(foreign)
    assert "not a depthkit checkpoint" in _one_line_naming(err, foreign)
    with pytest.raises(DataError) as err:
        read_checkpoint(tmp_path / "missing.pt")
    _one_line_naming(err, tmp_path / "missing.pt")


def test_weights_that_do_not_fit_the_spec(saved, tmp_path):
    _, path = saved
    data = torch.load(path, weights_only=True)
    data["spec"]["base_width"] = 8
    odd = tmp_path / "odd.pt"
    torch.save(data, odd)
    with pytest.raises(DataError) as err:
        load_model(odd)
    assert "do not fit" in _one_line_naming(err, odd)


def _edited(path, tmp_path, name, edit):
    data = torch.load(path, weights_only=True)
    edit(data)
    out = tmp_path / name
    torch.save(data, out)
    return out


def test_the_first_misfit_tensor_is_named(saved, tmp_path):
    """Was torch's first line 'Error(s) in loading state_dict for DepthCompletionNet:', which names nothing."""
    _, path = saved
    wider = _edited(path, tmp_path, "wider.pt", lambda d: d["spec"].update(base_width=8))
    with pytest.raises(DataError) as err:
        load_model(wider)
    msg = _one_line_naming(err, wider)
    assert "net.stem.0.weight is 4x5x3x3 in the file, 8x5x3x3 in this architecture" in msg, msg
    cut = _edited(path, tmp_path, "cut.pt", lambda d: d["state_dict"].pop("net.head.weight"))
    with pytest.raises(DataError, match="no weights for net.head.weight"):
        load_model(cut)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused_naming_the_tensor(saved, tmp_path, value):
    """Was a model loading fine and a pipeline failing later on 'depth_pred: contains N NaN or infinite value(s)'."""
    _, path = saved
    bad = _edited(path, tmp_path, "nan.pt", lambda d: d["state_dict"]["net.head.weight"].view(-1)[0].fill_(value))
    with pytest.raises(DataError) as err:
        load_model(bad)
    assert "NaN or infinite weights (net.head.weight)" in _one_line_naming(err, bad)


@pytest.mark.parametrize("epoch", ["x", -5, 2.5, None])
def test_an_epoch_that_is_not_a_count_is_refused(saved, tmp_path, epoch):
    """Was an internal error (int('x')) in predict.ednet after the model loaded."""
    _, path = saved
    bad = _edited(path, tmp_path, "epoch.pt", lambda d: d.update(epoch=epoch))
    with pytest.raises(DataError) as err:
        read_checkpoint(bad)
    assert "'epoch' must be a whole number" in _one_line_naming(err, bad)


def test_a_spec_claiming_a_huge_network_is_refused_before_building_it(saved, tmp_path):
    """A small file whose spec says base_width 512 (1.4 G parameters, 5 GB) was built in full before its weights
    were found not to fit (base_width 1024, variant 44: 30 GB, an out-of-memory kill)."""
    import resource

    _, path = saved
    liar = _edited(path, tmp_path, "liar.pt", lambda d: d["spec"].update(base_width=512))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(DataError, match="weights do not fit its 'ednet' architecture"):
        load_model(liar)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 500_000  # kB: nothing near 5 GB was taken


def test_a_named_pipe_is_refused_without_waiting_on_it(tmp_path):
    """Was 'no such file' (it exists); torch.load on it would wait for a writer."""
    import os

    fifo = tmp_path / "m.pt"
    os.mkfifo(fifo)
    with pytest.raises(DataError) as err:
        read_checkpoint(fifo)
    assert "is not a regular file (a named pipe or a device)" in _one_line_naming(err, fifo)
