import numpy as np
import pytest
import torch
from stage_frames import make_frame

from depthkit.errors import DataError, UsageError
from depthkit.registry import get

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit")


class TinySeg(torch.nn.Module):
    """A random 2-layer conv net with 4 classes at half resolution."""

    def __init__(self) -> None:
        super().__init__()
        self.a = torch.nn.Conv2d(3, 8, 3, stride=2, padding=1)
        self.b = torch.nn.Conv2d(8, 4, 1)

    def forward(self, x):
        return {"out": self.b(torch.relu(self.a(x)))}


class BadShape(torch.nn.Module):
    def forward(self, x):
        return x.mean(dim=1)   # 1×H×W floats: not class scores


class WrongMatmul(torch.nn.Module):
    def forward(self, x):
        return x @ x   # fails inside the TorchScript interpreter for a non-square image


def _script(tmp_path, module, name="net.pt"):
    torch.manual_seed(0)
    path = tmp_path / name
    torch.jit.script(module).save(str(path))
    return path


def test_torchscript_network_gives_argmax_plus_one(tmp_path, rng):
    torch.manual_seed(0)
    net = TinySeg().eval()
    path = tmp_path / "tiny.pt"
    torch.jit.script(net).save(str(path))
    rgb = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
    f = make_frame(rgb=rgb)
    get("segment", "torch-model")(path=str(path), names={0: "a", 1: "b", 2: "c", 3: "d"})(f)
    x = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255
    x = ((x - torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
         / torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))
    with torch.no_grad():
        ref = torch.nn.functional.interpolate(net(x)["out"], size=(24, 32), mode="bilinear", align_corners=False)
    expect = ref[0].argmax(0).numpy() + 1
    assert np.array_equal(f.labels, expect)
    assert all(f.label_names[i] == "abcd"[i - 1] for i in np.unique(f.labels))
    g = make_frame(rgb=rgb)
    get("segment", "torch-model")(path=str(path), background=int(expect.ravel()[0] - 1), components=True)(g)
    assert (g.labels == 0).sum() == (expect == expect.ravel()[0]).sum()


def test_bad_networks_are_one_line_errors(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a network at all")
    with pytest.raises(DataError, match="not a TorchScript network") as err:
        get("segment", "torch-model")(path=str(junk))(make_frame())
    assert "\n" not in str(err.value)
    bad = _script(tmp_path, BadShape())
    with pytest.raises(DataError, match="1×K×H×W"):
        get("segment", "torch-model")(path=str(bad))(make_frame())
    with pytest.raises(DataError, match="not found"):
        get("segment", "torch-model")(path=str(tmp_path / "missing.pt"))(make_frame())
    failing = _script(tmp_path, WrongMatmul(), "matmul.pt")
    with pytest.raises(DataError, match=r"image failed \[RuntimeError: Expected size") as err:
        get("segment", "torch-model")(path=str(failing))(make_frame())   # the cause, not the interpreter's header
    assert "\n" not in str(err.value) and "TorchScript interpreter" not in str(err.value)
    with pytest.raises(UsageError, match="required"):
        get("segment", "torch-model")()(make_frame())
    ok = _script(tmp_path, TinySeg(), "ok.pt")
    with pytest.raises(UsageError, match="three numbers"):
        get("segment", "torch-model")(path=str(ok), mean=[0.5])(make_frame())


def test_torchvision_architecture_with_weights(tmp_path):
    try:
        import torchvision.models.segmentation as tvseg
    except ImportError:
        torch.save({"x": torch.zeros(1)}, tmp_path / "w.pt")
        with pytest.raises(UsageError, match="torchvision"):
            get("segment", "torch-model")(path=str(tmp_path / "w.pt"), arch="lraspp_mobilenet_v3_large")(make_frame())
        return
    torch.manual_seed(0)
    net = tvseg.lraspp_mobilenet_v3_large(weights=None, weights_backbone=None, num_classes=3)
    torch.save(net.state_dict(), tmp_path / "w.pt")
    f = make_frame((32, 32))
    get("segment", "torch-model")(path=str(tmp_path / "w.pt"), arch="lraspp_mobilenet_v3_large", num_classes=3)(f)
    assert set(np.unique(f.labels)) <= {1, 2, 3}
    with pytest.raises(DataError, match="does not hold weights"):
        get("segment", "torch-model")(path=str(tmp_path / "w.pt"), arch="lraspp_mobilenet_v3_large", num_classes=5)(f)


def test_exported_program(tmp_path, rng):
    torch.manual_seed(0)
    net = TinySeg().eval()
    example = torch.zeros(1, 3, 24, 32)
    torch.export.save(torch.export.export(net, (example,)), str(tmp_path / "net.pt2"))
    f = make_frame(rgb=rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
    get("segment", "torch-model")(path=str(tmp_path / "net.pt2"))(f)
    assert set(np.unique(f.labels)) <= {1, 2, 3, 4}
    g = make_frame((24, 32))
    get("segment", "torch-model")(path=str(tmp_path / "net.pt2"), mean=[0, 0, 0], std=[1, 1, 1])(g)
    with torch.no_grad():
        ref = torch.nn.functional.interpolate(net(example)["out"], size=(24, 32), mode="bilinear")[0].argmax(0) + 1
    assert np.array_equal(g.labels, ref.numpy())


def test_hostile_parameters_and_files_are_one_line_errors_before_any_stage(tmp_path, capsys):
    """A folder, a garbage .pt2 (torch logged a whole traceback first), a bad device (reported as 'not a
    TorchScript network'), NaN / true in mean, 1e9 classes: one line each, from Pipeline.run before any stage."""
    from depthkit.pipeline import Pipeline

    def run(**params):
        stages = [{"stage": "segment", "plugin": "felzenszwalb"},
                  {"stage": "segment", "plugin": "torch-model", "params": params},
                  {"stage": "predict", "plugin": "per-object"}]
        f = make_frame()
        try:
            Pipeline.from_data(stages).run(f)
        finally:
            assert f.labels is None  # felzenszwalb, the first stage, never ran
    ok = _script(tmp_path, TinySeg(), "ok.pt")
    with pytest.raises(UsageError, match="is a folder, not a file"):
        run(path=str(tmp_path))
    (tmp_path / "g.pt2").write_bytes(b"garbage")
    with pytest.raises(DataError, match="not a .pt2 zip archive"):
        run(path=str(tmp_path / "g.pt2"))
    assert "Traceback" not in capsys.readouterr().err
    with pytest.raises(UsageError, match="parameter 'device': expected auto, cpu, cuda or cuda:N, got 'garbage'"):
        run(path=str(ok), device="garbage")
    with pytest.raises(UsageError, match="'mean' must be three finite numbers"):
        run(path=str(ok), mean=[float("nan"), 0, 0])
    with pytest.raises(UsageError, match="'mean' must be three numbers"):
        run(path=str(ok), mean=[True, False, True])
    with pytest.raises(UsageError, match="num_classes' must be ≤ 65535"):
        run(path=str(ok), arch="deeplabv3_resnet50", num_classes=10**9)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a network at all")
    with pytest.raises(DataError, match="not a TorchScript network"):
        run(path=str(junk))
