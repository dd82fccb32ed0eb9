import pytest
import torch
import torchvision

from pepso_lightning.pose.network import BACKBONES, IMAGENET_MEAN, IMAGENET_STD, PoseNet, build_backbone


@pytest.mark.parametrize("backbone", BACKBONES)
def test_flattened_size_matches_a_real_forward(backbone):
    net = PoseNet(backbone, image_size=(80, 56), orientation_outputs=4, head_width=16).eval()
    with torch.no_grad():
        features = net.features(torch.rand(2, 3, 56, 80))
    assert features.shape == (2, net.feature_size)
    assert net.position_head[0].in_features == net.feature_size


def test_backbone_keys_are_the_torchvision_keys():
    backbone, channels = build_backbone("resnet50")
    reference = torchvision.models.resnet50(weights=None).state_dict()
    assert channels == 2048
    assert set(backbone.state_dict()) == {k for k in reference if not k.startswith("fc.")}
    mobile, channels = build_backbone("mobilenet_v3_small")
    reference = torchvision.models.mobilenet_v3_small(weights=None).state_dict()
    assert channels == 576
    assert set(mobile.state_dict()) == {k for k in reference if k.startswith("features.")}


def test_backbone_has_no_global_pooling():
    backbone, _ = build_backbone("resnet18")
    assert not any(isinstance(m, torch.nn.AdaptiveAvgPool2d) for m in backbone.modules())
    assert backbone(torch.rand(1, 3, 128, 96)).shape == (1, 512, 4, 3)


def test_normalisation_happens_inside_the_network():
    torch.manual_seed(0)
    net = PoseNet("resnet18_half", image_size=(64, 48), orientation_outputs=4).eval()
    image = torch.rand(2, 3, 48, 64)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    with torch.no_grad():
        manual = torch.flatten(net.bottleneck(net.backbone((image - mean) / std)), 1)
        assert torch.allclose(net.features(image), manual)
    assert "mean" not in net.state_dict()  # constants, not weights


def test_bottleneck_width_stride_and_optional_batch_norm():
    net = PoseNet(
        "resnet18", image_size=(160, 128), bottleneck_width=48, bottleneck_batch_norm=True, orientation_outputs=4
    )
    conv = net.bottleneck[0]
    assert (conv.kernel_size, conv.stride, conv.out_channels) == ((3, 3), (2, 2), 48)
    assert isinstance(net.bottleneck[1], torch.nn.BatchNorm2d)
    assert net.feature_size == 48 * 3 * 2  # 160x128 -> 5x4 after the backbone -> 3x2
    assert not isinstance(PoseNet("resnet18_half", (64, 48), orientation_outputs=4).bottleneck[1], torch.nn.BatchNorm2d)
    # a 1x1 bottleneck map with BatchNorm: the size probe must not trip BN's one-value check
    tiny = PoseNet("resnet18_half", (64, 48), bottleneck_batch_norm=True, orientation_outputs=4)
    assert tiny.feature_size == tiny.bottleneck[0].out_channels * 1 * 1 and tiny.training


def test_heads_are_fc_relu_fc():
    net = PoseNet("resnet18_half", image_size=(64, 48), head_width=64, orientation_outputs=10**3)
    for head, outputs in ((net.position_head, 3), (net.orientation_head, 1000)):
        assert [type(m) for m in head] == [torch.nn.Linear, torch.nn.ReLU, torch.nn.Linear]
        assert head[0].out_features == 64 and head[2].out_features == outputs


def test_slack_input_changes_outputs_and_none_means_zero():
    torch.manual_seed(0)
    net = PoseNet(
        "resnet18_half", image_size=(64, 48), orientation_outputs=4, slack_input=True, slack_scale=0.05
    ).eval()
    assert net.position_head[0].in_features == net.feature_size + 1
    image = torch.rand(2, 3, 48, 64)
    with torch.no_grad():
        p0, q0 = net(image)
        pz, qz = net(image, torch.zeros(2))
        p1, q1 = net(image, torch.tensor([20.0, -20.0]))
    assert torch.equal(p0, pz) and torch.equal(q0, qz)
    assert not torch.allclose(p0, p1) and not torch.allclose(q0, q1)
    # The slack enters as slack * slack_scale: the head sees exactly that feature.
    seen = {}

    def keep_input(module, inputs, output):
        seen["x"] = inputs[0]

    net.position_head[0].register_forward_hook(keep_input)
    with torch.no_grad():
        net(image, torch.tensor([20.0, -10.0]))
    assert torch.allclose(seen["x"][:, -1], torch.tensor([1.0, -0.5]))


def test_regression_output_is_unit_norm():
    net = PoseNet("resnet18_half", image_size=(64, 48), orientation_outputs=4)
    _, q = net(torch.rand(3, 3, 48, 64))
    assert torch.allclose(q.norm(dim=1), torch.ones(3), atol=1e-6)


def test_clear_errors():
    with pytest.raises(ValueError, match="backbone must be one of"):
        build_backbone("vgg16")
    net = PoseNet("resnet18_half", image_size=(64, 48), orientation_outputs=4, slack_input=True)
    with pytest.raises(ValueError, match=r"image_size \(width, height\) = \(64, 48\)"):
        net(torch.rand(1, 3, 64, 48))
    with pytest.raises(ValueError, match="slack must have shape"):
        net(torch.rand(2, 3, 48, 64), torch.zeros(3))
    with pytest.raises(ValueError, match="bottleneck_width"):
        PoseNet("resnet18_half", image_size=(64, 48), bottleneck_width=0)
