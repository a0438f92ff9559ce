import pytest
import torch

from isp.nn.unet1d import ConditionalUnet1D


def test_shapes_and_parameter_count():
    net = ConditionalUnet1D(10, global_cond_dim=256)
    # Diffusion Policy's U-Net at 256/512/1024 with a 256-d condition has about 66.7 M parameters
    n = sum(p.numel() for p in net.parameters())
    assert 66e6 < n < 67.5e6, n
    tiny = ConditionalUnet1D(10, global_cond_dim=12, down_dims=(16, 32, 64), step_embed_dim=16)
    x = torch.randn(5, 16, 10)
    out = tiny(x, torch.arange(5), torch.randn(5, 12))
    assert out.shape == (5, 16, 10)
    assert tiny(x, 7, torch.randn(5, 12)).shape == (5, 16, 10)  # scalar step broadcast


def test_sequences_are_independent_in_a_batch(generator):
    """GroupNorm and FiLM act per sequence: running N sequences together = running each alone."""
    torch.manual_seed(0)
    net = ConditionalUnet1D(10, global_cond_dim=6, down_dims=(16, 32), step_embed_dim=16).double()
    x = torch.randn(4, 8, 10, generator=generator, dtype=torch.float64)
    cond = torch.randn(4, 6, generator=generator, dtype=torch.float64)
    k = torch.tensor([0, 3, 50, 99])
    together = net(x, k, cond)
    alone = torch.cat([net(x[i : i + 1], k[i : i + 1], cond[i : i + 1]) for i in range(4)])
    torch.testing.assert_close(together, alone, rtol=1e-12, atol=1e-12)
    # and the output does depend on the step and the condition
    assert not torch.allclose(net(x, k + 1, cond), together)
    assert not torch.allclose(net(x, k, cond + 1), together)


def test_bad_inputs_name_the_shape():
    net = ConditionalUnet1D(10, global_cond_dim=6, down_dims=(16, 32, 64), step_embed_dim=16)
    with pytest.raises(ValueError, match="divisible by 4"):
        net(torch.randn(2, 6, 10), 0, torch.randn(2, 6))
    with pytest.raises(ValueError, match=r"global_cond must be \(2, 6\)"):
        net(torch.randn(2, 8, 10), 0, torch.randn(2, 5))
    with pytest.raises(ValueError, match=r"\(N, horizon, 10\)"):
        net(torch.randn(2, 10, 8), 0, torch.randn(2, 6))
    with pytest.raises(ValueError, match="divisible by n_groups"):
        ConditionalUnet1D(10, down_dims=(12, 24))


def test_mish_is_torch_mish_in_value_and_gradient():
    from isp.nn.unet1d import Mish

    x = (torch.randn(4000, dtype=torch.float64) * 8).requires_grad_()
    (ours,) = torch.autograd.grad(Mish()(x).sum(), x)
    (theirs,) = torch.autograd.grad(torch.nn.functional.mish(x).sum(), x)
    assert torch.allclose(Mish()(x), torch.nn.functional.mish(x), rtol=0, atol=1e-12)
    assert torch.allclose(ours, theirs, rtol=0, atol=1e-12)
