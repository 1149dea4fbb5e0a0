"""Table I: every stage's output shape, and the forward contract of SemiResNeXtUnet."""

import pytest
import torch

from app.segmentation.model import (
    INPUT_SIZE_PX,
    NUM_CLASSES,
    STAGE_SHAPES,
    ResNeXtBottleneck,
    SemiResNeXtUnet,
    build_model,
    multiply_accumulates,
    vein_probability,
)


@pytest.fixture(scope="module")
def model() -> SemiResNeXtUnet:
    torch.manual_seed(0)
    return build_model().eval()


def test_every_stage_matches_table_one(model):
    x = torch.rand(2, 1, INPUT_SIZE_PX, INPUT_SIZE_PX)
    with torch.no_grad():
        stages = model.forward_stages(x)
    assert list(stages) == list(STAGE_SHAPES)
    for name, (channels, side) in STAGE_SHAPES.items():
        assert tuple(stages[name].shape) == (2, channels, side, side), name


def test_table_one_sizes_literally():
    # Written out from the paper, independent of STAGE_SHAPES.
    expected = {
        "conv1": (64, 32), "conv2": (256, 16), "conv3": (512, 8), "deconv4": (256, 16),
        "conv5": (256, 16), "conv6": (256, 16), "deconv7": (128, 32), "conv8": (128, 32),
        "conv9": (128, 32), "deconv10": (64, 64), "conv11": (64, 64), "conv12": (64, 64),
        "conv13": (2, 64),
    }  # fmt: skip
    assert dict(STAGE_SHAPES) == expected


def test_forward_equals_last_stage(model):
    x = torch.rand(3, 1, 64, 64)
    with torch.no_grad():
        assert torch.allclose(model(x), model.forward_stages(x)["conv13"], atol=1e-6)


def test_bottlenecks_are_grouped_resnext():
    m = SemiResNeXtUnet()
    blocks = [b for b in m.modules() if isinstance(b, ResNeXtBottleneck)]
    assert len(blocks) == 6
    widths = [b.grouped[0].in_channels for b in blocks]
    assert widths == [128, 128, 128, 256, 256, 256]
    assert all(b.grouped[0].groups == 32 for b in blocks)
    assert [b.expand[0].out_channels for b in blocks] == [256] * 3 + [512] * 3


def test_probability_in_unit_interval(model):
    with torch.no_grad():
        p = vein_probability(model(torch.rand(2, 1, 64, 64)))
    assert p.shape == (2, 64, 64)
    assert float(p.min()) >= 0.0 and float(p.max()) <= 1.0
    assert NUM_CLASSES == 2


def test_bad_cardinality_is_refused():
    with pytest.raises(ValueError, match="cardinality"):
        ResNeXtBottleneck(64, 100, 256, cardinality=32)


def test_multiply_accumulates_of_single_layers():
    conv = torch.nn.Conv2d(512, 256, 3, padding=1)
    assert multiply_accumulates(conv, side_px=16, in_channels=512) == 16 * 16 * 256 * 9 * 512
    grouped = torch.nn.Conv2d(128, 128, 3, padding=1, groups=32)
    assert multiply_accumulates(grouped, side_px=16, in_channels=128) == 16 * 16 * 128 * 9 * 4
    # A stride-2 transposed convolution: every input pixel meets every weight once.
    deconv = torch.nn.ConvTranspose2d(512, 256, 3, stride=2, padding=1, output_padding=1)
    assert multiply_accumulates(deconv, side_px=8, in_channels=512) == 8 * 8 * 512 * 9 * 256


def test_multiply_accumulates_of_table_one(model):
    def bottlenecks(side, cin, mid, out, in_side):
        # The first block's 1x1 reduce runs at its input side; its 3x3 and shortcut stride.
        first = in_side * in_side * cin * mid + side * side * (mid * 9 * mid // 32 + mid * out + cin * out)
        rest = 2 * side * side * (out * mid + mid * 9 * mid // 32 + mid * out)
        return first + rest

    encoder = 32 * 32 * 64 * 9 + bottlenecks(16, 64, 128, 256, 16) + bottlenecks(8, 256, 256, 512, 16)
    decoder = (
        8 * 8 * 512 * 9 * 256 + 16 * 16 * 256 * 9 * (512 + 256)  # deconv4, conv5, conv6
        + 16 * 16 * 256 * 9 * 128 + 32 * 32 * 128 * 9 * (192 + 128)  # deconv7, conv8, conv9
        + 32 * 32 * 128 * 9 * 64 + 64 * 64 * 64 * 9 * (65 + 64)  # deconv10, conv11, conv12
        + 64 * 64 * 2 * 9 * 64  # conv13
    )  # fmt: skip
    assert multiply_accumulates(model) == encoder + decoder
    assert 1.4e9 < encoder + decoder < 1.6e9
