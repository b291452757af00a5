"""The Table 1 audio encoder E_a."""

import copy

import pytest
import torch

from diffgesture_lite import WavEncoder
from diffgesture_lite.data import AUDIO_LEN, SR
from diffgesture_lite.encoder import TABLE1_SHAPES

TABLE1 = [(16, 7891), (32, 1313), (64, 217), (32, 34)]  # docs/paper.md, Table 1 "out shape"
# docs/paper.md, Table 1 "op": (in, out, kernel, stride, padding, BatchNorm + LeakyReLU(0.3))
TABLE1_OPS = [(1, 16, 15, 5, 1600, True), (16, 32, 15, 6, 0, True), (32, 64, 15, 6, 0, True),
              (64, 32, 15, 6, 0, False)]


def _conv_arithmetic():
    """Table 1's shapes, receptive field and frame hop from its ops alone.

    A conv maps length L to floor((L + 2p - k) / s) + 1. Output position j of the whole stack
    reads input samples [j * jump - pad, j * jump - pad + rf), where jump is the product of the
    strides, rf = 1 + sum_l (k_l - 1) * (product of the strides before l), and pad the first
    layer's padding (the later layers have none), measured in input samples.
    """
    L, shapes, rf, jump = AUDIO_LEN, [], 1, 1
    for _, cout, k, stride, pad, _ in TABLE1_OPS:
        L = (L + 2 * pad - k) // stride + 1
        shapes.append((cout, L))
        rf += (k - 1) * jump
        jump *= stride
    return shapes, rf, jump, TABLE1_OPS[0][4]


@pytest.fixture(scope="module")
def encoder():
    torch.manual_seed(0)
    return WavEncoder()


def test_parameter_count(encoder):
    # conv weights and biases (cin k + 1) cout, plus BatchNorm's weight and bias (2 cout)
    want = sum((cin * k + 1) * cout + 2 * cout * bn for cin, cout, k, _, _, bn in TABLE1_OPS)
    assert want == 69_728                                                    # docs/paper.md
    assert sum(p.numel() for p in encoder.parameters()) == want


def test_block_shapes_are_table1(encoder):
    shapes, *_ = _conv_arithmetic()
    assert shapes == TABLE1                                # Table 1's shapes follow from its ops
    assert [tuple(s) for s in encoder.block_shapes()] == TABLE1              # a forward pass gives them
    assert [tuple(s) for s in TABLE1_SHAPES] == [tuple(s) for s in encoder.block_shapes()]  # the exported constant
    assert encoder.training  # block_shapes() restores the mode


def test_blocks_are_table1_ops(encoder):
    for block, (cin, cout, k, stride, pad, act) in zip(encoder.blocks, TABLE1_OPS):
        conv = block[0]
        assert (conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding) == \
            (cin, cout, (k,), (stride,), (pad,))
        assert len(block) == (3 if act else 1)
        if act:
            assert isinstance(block[1], torch.nn.BatchNorm1d) and block[2].negative_slope == 0.3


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
    _, rf_want, jump, _ = _conv_arithmetic()
    rf, seconds = WavEncoder.receptive_field()
    assert rf == rf_want == 1 + 14 * (1 + 5 + 30 + 180) and jump == 5 * 6 * 6 * 6
    assert seconds == pytest.approx(rf / SR)
    # empirically: in eval mode (BatchNorm frozen) a middle output frame depends on exactly rf
    # consecutive input samples, and the next frame's window starts jump samples later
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
        assert support[1] - support[0] == jump
    finally:
        encoder.train()


def test_each_frame_hears_only_its_window(encoder):
    """Perturb single audio samples and see which output frames move: exactly the frames k whose
    window [k jump - pad, k jump - pad + rf) (from the conv arithmetic) holds the sample, the
    first and last frames' windows clipped by the zero padding. In float64 and eval mode (frozen
    BatchNorm), a frame that does not read a sample cannot change at all, and one that reads it
    changes for a unit bump by >= 1.7e-4 (measured, at the edges of its window): 1e-5 and
    1e-12 leave wide margins on both sides."""
    _, rf, jump, pad = _conv_arithmetic()
    windows = [(k * jump - pad, k * jump - pad + rf) for k in range(34)]
    edges = {i for k in (0, 1, 17, 33) for i in (windows[k][0] - 1, windows[k][0], windows[k][1] - 1, windows[k][1])}
    g = torch.Generator().manual_seed(0)
    picks = sorted({i for i in edges if 0 <= i < AUDIO_LEN} | {0, AUDIO_LEN - 1}
                   | set(torch.randint(0, AUDIO_LEN, (4,), generator=g).tolist()))   # 16 single-sample bumps
    net = copy.deepcopy(encoder).double().eval()
    x = torch.randn(1, AUDIO_LEN, generator=g, dtype=torch.float64) * 0.1
    batch = x.repeat(len(picks) + 1, 1)                    # row 0 unperturbed, then one bump per row
    for row, i in enumerate(picks, start=1):
        batch[row, i] += 1.0
    with torch.no_grad():
        y = net(batch)                                     # (1 + P, 34, 32)
    change = (y[1:] - y[:1]).abs().amax(-1)                # (P, 34) per frame
    for row, i in enumerate(picks):
        hears = torch.tensor([s <= i < e for s, e in windows])   # (34,) the frames that read sample i
        assert change[row][hears].min() > 1e-5, (i, change[row])
        assert change[row][~hears].max() < 1e-12, (i, change[row])
    assert sum(windows[0][0] <= i < windows[0][1] for i in picks) > 1    # the padded edge is tested
