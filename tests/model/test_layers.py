"""The members' layers (:mod:`detgn.model.layers`): the causal convolution, eager and compiled."""

import pytest
import torch

from detgn.model.layers import MemberConv1d


def test_causal_convolution():
    conv = MemberConv1d(2, 3, 4, kernel=3, dilation=2)
    x = torch.randn(2, 5, 20, 3)
    y = conv(x)
    x2 = x.clone()
    x2[:, :, 12:] += 10.0  # change the "future" from step 12 on
    y2 = conv(x2)
    torch.testing.assert_close(y[:, :, :12], y2[:, :, :12])
    assert not torch.allclose(y[:, :, 12:], y2[:, :, 12:])


@pytest.mark.slow  # torch.compile, several processes or a whole demo: minutes on some CPUs
@pytest.mark.parametrize("dilation", [1, 4, 8])
def test_compiled_convolution_shifts_outputs_like_eager_stacks_inputs(dilation):
    """Under ``torch.compile`` the convolution shifts its taps' outputs instead of stacking shifted
    inputs: same values and gradients, also where a tap reaches back past the first step
    (dilation 8, 2 taps back = 16 > 12 steps)."""
    torch.manual_seed(0)
    conv = MemberConv1d(2, 3, 4, kernel=3, dilation=dilation)
    x = torch.randn(2, 5, 12, 3, requires_grad=True)
    y = conv(x)
    grads = torch.autograd.grad(y.square().sum(), [x, conv.weight, conv.bias])
    compiled = torch.compile(conv)
    yc = compiled(x)
    torch.testing.assert_close(yc, y)
    for g, gc in zip(grads, torch.autograd.grad(yc.square().sum(), [x, conv.weight, conv.bias]), strict=True):
        torch.testing.assert_close(gc, g)
