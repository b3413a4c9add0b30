"""Backbone weights load strictly: every tensor of the ResNet or a clear error."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")
torchvision = pytest.importorskip("torchvision")

from sogt.errors import SogtError  # noqa: E402
from sogt.train.model import load_backbone  # noqa: E402


def _imagenet_like(seed: int = 0) -> dict:
    """A ResNet-18 state_dict as torchvision's ImageNet files hold it (no BatchNorm counters)."""
    torch.manual_seed(seed)
    net = torchvision.models.resnet18(weights=None)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_()
    return {k: v for k, v in net.state_dict().items() if not k.endswith("num_batches_tracked")}


@pytest.mark.parametrize("layout", ["plain", "state_dict", "module.", "backbone.", "model+module."])
def test_common_checkpoint_layouts_load_every_tensor(tmp_path, layout):
    state = _imagenet_like()
    if layout == "state_dict":
        saved = {"state_dict": state, "epoch": 90}
    elif layout == "model+module.":
        saved = {"model": {"module." + k: v for k, v in state.items()}}
    elif layout.endswith("."):
        saved = {layout + k: v for k, v in state.items()}
    else:
        saved = state
    torch.save(saved, tmp_path / "w.pt")
    net = torchvision.models.resnet18(weights=None)
    load_backbone(net, str(tmp_path / "w.pt"))
    got = net.state_dict()
    for k, v in state.items():
        if not k.startswith("fc."):
            assert torch.equal(got[k], v), k


def test_keys_that_fit_nothing_are_an_error_naming_them(tmp_path):
    state = _imagenet_like()
    torch.save({"encoder_v2." + k: v for k, v in state.items()}, tmp_path / "w.pt")
    body = sum(not k.startswith("fc.") for k in state)  # all of these missing; with fc, unexpected
    with pytest.raises(SogtError, match=rf"do not fit the network: {body} missing \(bn1\.bias, .*\); "
                                        rf"{len(state)} unexpected \(encoder_v2\.bn1\.bias"):
        load_backbone(torchvision.models.resnet18(weights=None), str(tmp_path / "w.pt"))


def test_a_missing_layer_and_another_backbone_are_errors(tmp_path):
    state = _imagenet_like()
    del state["layer4.1.conv2.weight"]
    torch.save(state, tmp_path / "w.pt")
    with pytest.raises(SogtError, match=r"1 missing \(layer4\.1\.conv2\.weight\)"):
        load_backbone(torchvision.models.resnet18(weights=None), str(tmp_path / "w.pt"))
    torch.save(_imagenet_like(), tmp_path / "r18.pt")
    with pytest.raises(SogtError, match=r"(missing|is \(.*\), the network's)"):
        load_backbone(torchvision.models.resnet34(weights=None), str(tmp_path / "r18.pt"))


def test_linear_dense_heads_are_the_sigmoid_heads_before_their_sigmoid():
    """dense_head "linear" (SO-Pose's) gives the decoders' raw xyz and Q; "sigmoid" squashes
    the same values; nothing else changes (rot6d and SITE read the heads' outputs)."""
    from sogt.train.model import NetConfig, SOPoseNet

    torch.manual_seed(0)
    linear = SOPoseNet(NetConfig(n_objects=2, backbone="resnet18", in_res=64, width=8, n_regions=4,
                                 dense_head="linear")).eval()
    squashed = SOPoseNet(NetConfig(n_objects=2, backbone="resnet18", in_res=64, width=8, n_regions=4)).eval()
    squashed.load_state_dict(linear.state_dict())
    rgb = torch.randint(0, 256, (3, 3, 64, 64), dtype=torch.uint8)
    obj, coord = torch.tensor([0, 1, 1]), torch.rand(3, 2, 16, 16)
    with torch.no_grad():
        a, b = linear(rgb, obj, coord), squashed(rgb, obj, coord)
    for key in ("xyz", "q"):
        assert torch.allclose(torch.sigmoid(a[key]), b[key], atol=1e-6)
        assert (a[key] < 0).any() or (a[key] > 1).any()  # not squashed
    assert torch.equal(a["mask"], b["mask"]) and torch.equal(a["region"], b["region"])
