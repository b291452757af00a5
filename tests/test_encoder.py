"""The Table 1 audio encoder E_a."""

import pytest
import torch

from diffgesture_lite import WavEncoder
from diffgesture_lite.data import AUDIO_LEN, SR
from diffgesture_lite.encoder import TABLE1_SHAPES

TABLE1 = [(16, 7891), (32, 1313), (64, 217), (32, 34)]  # REFERENCE.md, Table 1 "out shape"


@pytest.fixture(scope="module")
def encoder():
    torch.manual_seed(0)
    return WavEncoder()


def test_parameter_count(encoder):
    assert sum(p.numel() for p in encoder.parameters()) == 69_728


def test_block_shapes_are_table1(encoder):
    assert [tuple(s) for s in encoder.block_shapes()] == TABLE1
    assert [tuple(s) for s in TABLE1_SHAPES] == TABLE1
    assert encoder.training  # block_shapes() restores the mode


def test_block_shapes_follow_conv_arithmetic(encoder):
    L = AUDIO_LEN
    for block, (channels, length) in zip(encoder.blocks, TABLE1):
        conv = block[0]
        L = (L + 2 * conv.padding[0] - conv.kernel_size[0]) // conv.stride[0] + 1
        assert (conv.out_channels, L) == (channels, length)
    # only the last block has no BatchNorm + LeakyReLU(0.3)
    assert [len(b) for b in encoder.blocks] == [3, 3, 3, 1]
    assert all(b[2].negative_slope == 0.3 for b in encoder.blocks[:3])


def test_forward_shape(encoder):
    audio = torch.randn(3, AUDIO_LEN, generator=torch.Generator().manual_seed(0)) * 0.1
    feat = encoder(audio)
    assert feat.shape == (3, 34, 32)
    assert torch.isfinite(feat).all()
    feat2, outs = encoder(audio, return_all=True)
    torch.testing.assert_close(feat2, feat)
    assert [tuple(o.shape) for o in outs] == [(3, *s) for s in TABLE1]
    torch.testing.assert_close(outs[-1].transpose(1, 2), feat)


@pytest.mark.parametrize("bad, match", [
    (torch.zeros(2, AUDIO_LEN - 1), "shape"),
    (torch.zeros(AUDIO_LEN), "shape"),
    (torch.zeros(2, AUDIO_LEN, dtype=torch.long), "float"),
    (torch.full((2, AUDIO_LEN), float("nan")), "NaN"),
    (torch.zeros(2, AUDIO_LEN).tolist(), "Tensor"),
])
def test_bad_input_raises(encoder, bad, match):
    with pytest.raises(ValueError, match=match):
        encoder(bad)


def test_receptive_field(encoder):
    rf, seconds = WavEncoder.receptive_field()
    assert isinstance(rf, int) and rf > 0
    assert seconds == pytest.approx(rf / SR)
    assert 0.05 < seconds < 0.5  # a few motion frames' worth of audio
    # empirically: in eval mode (BatchNorm frozen) a middle output frame depends on exactly rf
    # consecutive input samples, and the next frame's window starts 5 * 6 * 6 * 6 samples later
    encoder.eval()
    try:
        x = torch.zeros(1, AUDIO_LEN, requires_grad=True)
        y = encoder(x)
        support = []
        for j in (17, 18):
            (g,) = torch.autograd.grad(y[0, j].sum(), x, retain_graph=True)
            nz = (g[0] != 0).nonzero().squeeze(1)
            assert nz.numel() == rf == int(nz.max() - nz.min()) + 1
            support.append(int(nz.min()))
        assert support[1] - support[0] == 5 * 6 * 6 * 6
    finally:
        encoder.train()
