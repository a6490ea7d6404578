"""Segmentation networks: shapes, the attention block's equations, the auxiliary loss."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from companion.perception.losses import combined_loss, segmentation_loss
from companion.perception.models import REGISTRY, build
from companion.perception.models.blocks import AttentionBlock
from companion.perception.models.canh import CanhNet
from companion.perception.models.fan import ChannelAttention


@pytest.mark.parametrize("name", sorted(REGISTRY))
@pytest.mark.parametrize("hw", [(64, 96), (75, 101), (33, 47)])
def test_logits_have_the_input_size_for_odd_sizes(name: str, hw: tuple[int, int]) -> None:
    model = build(name, 23).eval()
    with torch.inference_mode():
        out = model(torch.randn(2, 3, *hw))
    assert out.shape == (2, 23, *hw)
    assert torch.isfinite(out).all()


def test_paper_network_returns_aux_logits_only_in_training() -> None:
    model = CanhNet()
    main, aux = model.train()(torch.randn(2, 3, 64, 96))
    assert main.shape == aux.shape == (2, 23, 64, 96)
    assert isinstance(model.eval()(torch.randn(1, 3, 64, 96)), torch.Tensor)


def test_attention_block_follows_its_equations_on_a_tiny_tensor() -> None:
    torch.manual_seed(0)
    block = AttentionBlock(2)
    f = torch.randn(1, 2, 3, 4)
    # By hand: g = mean over H, W; g' = W1 g + b1; f' = 3x3 conv of f (zero padding);
    # out = f + f' * g'.
    g = f.mean(dim=(2, 3))  # (1, 2)
    w1 = block.context.weight[:, :, 0, 0]
    g_prime = g @ w1.T + block.context.bias
    f_prime = torch.zeros_like(f)
    padded = F.pad(f, (1, 1, 1, 1))
    w2, b2 = block.local.weight, block.local.bias
    for o in range(2):
        for y in range(3):
            for x in range(4):
                f_prime[0, o, y, x] = (padded[0, :, y : y + 3, x : x + 3] * w2[o]).sum() + b2[o]
    expected = f + f_prime * g_prime[:, :, None, None]
    assert torch.allclose(block(f), expected, atol=1e-6)


def test_fan_channel_attention_follows_its_equations_on_a_tiny_tensor() -> None:
    torch.manual_seed(1)
    block = ChannelAttention(dim=4, heads=2, mlp_ratio=1.0).eval()
    with torch.no_grad():
        block.temperature.copy_(torch.tensor([0.5, 2.0]).reshape(2, 1, 1))
    x = torch.randn(1, 6, 4)  # 6 tokens on a 2x3 grid, 2 heads of 2 channels
    # By hand, per head:
    # a_c = sigmoid(sum_t softmax_t(q)[t, c] * mean_j softmax_t(x)[t, j]) * tau;
    # out[t, c] = a_c * LayerNorm(mlp(x))[t, c].
    q = x[0] @ block.q.weight.T + block.q.bias
    v = block.norm(block.mlp(x, 2, 3))[0]
    expected = torch.zeros(6, 4)
    for head, tau in enumerate((0.5, 2.0)):
        cols = slice(2 * head, 2 * head + 2)
        sq = torch.softmax(q[:, cols], dim=0)
        sk = torch.softmax(x[0, :, cols], dim=0).mean(dim=1)
        for c in range(2):
            a = torch.sigmoid((sq[:, c] * sk).sum()) * tau
            expected[:, 2 * head + c] = a * v[:, 2 * head + c]
    with torch.no_grad():
        assert torch.allclose(block(x, 2, 3)[0], expected, atol=1e-6)


def test_auxiliary_loss_weighting() -> None:
    main, aux = torch.tensor(2.0), torch.tensor(6.0)
    assert combined_loss(main, aux, 1.0) == 2.0
    assert combined_loss(main, aux, 0.0) == 6.0
    assert torch.isclose(combined_loss(main, aux, 0.7), torch.tensor(0.7 * 2.0 + 0.3 * 6.0))
    with pytest.raises(ValueError, match="lam"):
        combined_loss(main, aux, 1.5)


def test_unlabeled_pixels_do_not_count_in_the_loss() -> None:
    logits = torch.randn(1, 23, 4, 4)
    target = torch.full((1, 4, 4), 3)
    base = segmentation_loss(logits, target, None)
    target2 = target.clone()
    target2[0, 0, 0] = 0
    masked = F.cross_entropy(logits, target2, ignore_index=0)
    assert torch.isclose(segmentation_loss(logits, target2, None), masked)
    assert not torch.isclose(base, masked)
