"""Properties of the CNMP network: masking, subset conditioning, locally weighted aggregation, images."""

from __future__ import annotations

import math

import pytest
import torch

from cnmp_cli import CNMP, CNMPConfig
from cnmp_cli.model.cnmp import Batch


def run(net: CNMP, sigma_lw: float | None = None, **tensors):
    """The network on a batch given as keyword tensors."""
    return net(Batch(**tensors), sigma_lw)


def model(**kw) -> CNMP:
    torch.manual_seed(0)
    return CNMP(CNMPConfig(sm_dim=3, param_dim=2, hidden=32, latent=16, **kw)).eval()


def inputs(n=4, m=7, B=2):
    g = torch.Generator().manual_seed(1)
    return dict(
        obs_t=torch.rand(B, n, 1, generator=g),
        obs_y=torch.randn(B, n, 3, generator=g),
        obs_dim_mask=torch.ones(B, n, 3),
        obs_mask=torch.ones(B, n),
        query_t=torch.rand(B, m, 1, generator=g),
        params=torch.randn(B, 2, generator=g),
    )


def test_padded_observation_slots_leave_the_representation_unchanged():
    net = model()
    x = inputs(n=3)
    mu, sigma = run(net, **x)
    padded = dict(x)
    padded["obs_t"] = torch.cat([x["obs_t"], torch.rand(2, 4, 1) * 9], dim=1)
    padded["obs_y"] = torch.cat([x["obs_y"], torch.randn(2, 4, 3) * 50], dim=1)
    padded["obs_dim_mask"] = torch.ones(2, 7, 3)
    padded["obs_mask"] = torch.cat([torch.ones(2, 3), torch.zeros(2, 4)], dim=1)
    mu_p, sigma_p = run(net, **padded)
    torch.testing.assert_close(mu_p, mu, rtol=0, atol=1e-6)
    torch.testing.assert_close(sigma_p, sigma, rtol=0, atol=1e-6)


def test_samples_with_different_numbers_of_observations_batch_like_alone():
    net = model()
    x = inputs(n=4)
    x["obs_mask"] = torch.tensor([[1.0, 1, 0, 0], [1, 1, 1, 1]])
    mu, _ = run(net, **x)
    alone = {k: v[:1] for k, v in x.items()}
    alone = {
        **alone,
        "obs_t": alone["obs_t"][:, :2],
        "obs_y": alone["obs_y"][:, :2],
        "obs_dim_mask": alone["obs_dim_mask"][:, :2],
        "obs_mask": alone["obs_mask"][:, :2],
    }
    mu_alone, _ = run(net, **alone)
    torch.testing.assert_close(mu[:1], mu_alone, rtol=0, atol=1e-6)


def test_conditioning_on_a_subset_of_dims_ignores_the_values_of_the_others():
    net = model()
    x = inputs()
    x["obs_dim_mask"] = torch.tensor([1.0, 0.0, 0.0]).expand(2, 4, 3).clone()
    mu, _ = run(net, **x)
    changed = dict(x, obs_y=x["obs_y"].clone())
    changed["obs_y"][..., 1:] += 100.0
    mu_changed, _ = run(net, **changed)
    torch.testing.assert_close(mu_changed, mu, rtol=0, atol=1e-6)
    changed["obs_y"][..., 0] += 1.0  # the observed dim does matter
    assert (run(net, **changed)[0] - mu).abs().max() > 1e-3


def test_locally_weighted_aggregation_tends_to_the_plain_mean_as_sigma_lw_grows():
    net = model()
    x = inputs()
    with torch.no_grad():
        mean_mu, _ = run(net, **x, sigma_lw=math.inf)
        gaps = [float((run(net, **x, sigma_lw=s)[0] - mean_mu).abs().max()) for s in (0.05, 0.5, 5.0, 500.0)]
    assert gaps[0] > 1e-3
    assert all(a >= b for a, b in zip(gaps, gaps[1:], strict=False))
    assert gaps[-1] < 1e-5


def test_locally_weighted_aggregation_follows_the_nearest_observation_for_a_small_width():
    net = model()
    x = inputs(n=2, m=1, B=1)
    x["obs_t"] = torch.tensor([[[0.0], [1.0]]])
    x["query_t"] = torch.tensor([[[0.05]]])
    near_first, _ = run(net, **x, sigma_lw=0.01)
    only_first = dict(x, obs_mask=torch.tensor([[1.0, 0.0]]))
    torch.testing.assert_close(near_first, run(net, **only_first, sigma_lw=0.01)[0], rtol=0, atol=1e-5)


def test_sigma_never_falls_below_its_floor():
    net = model(sigma_min=0.05)
    with torch.no_grad():
        net.query[-1].bias[3:] = -1e4
    _, sigma = run(net, **inputs())
    assert torch.all(sigma >= 0.05)
    assert torch.all(torch.isfinite(sigma))


def test_image_features_join_encoder_and_query():
    torch.manual_seed(0)
    net = CNMP(CNMPConfig(sm_dim=2, image_shape=(32, 32), hidden=16, latent=8)).eval()
    assert [m.out_channels for m in net.image_encoder.convs if isinstance(m, torch.nn.Conv2d)] == [
        8,
        16,
        32,
        64,
    ]
    x = dict(
        obs_t=torch.rand(1, 2, 1),
        obs_y=torch.randn(1, 2, 2),
        obs_dim_mask=torch.ones(1, 2, 2),
        obs_mask=torch.ones(1, 2),
        query_t=torch.rand(1, 5, 1),
    )
    blank = torch.zeros(1, 32, 32, dtype=torch.uint8)
    wall = blank.clone()
    wall[:, :16, 10:14] = 255
    assert (run(net, **x, image=blank)[0] - run(net, **x, image=wall)[0]).abs().max() > 1e-4


def test_keypoints_pool_to_an_8x8_map_of_raw_scores():
    encoder = CNMP(CNMPConfig(sm_dim=2, image_shape=(32, 32, 3), image_head="keypoints")).image_encoder
    assert encoder.convs(torch.zeros(1, 3, 32, 32)).shape == (1, 64, 8, 8)
    assert not isinstance(encoder.convs[-1], torch.nn.ReLU)  # the soft-argmax reads raw scores
    assert encoder.head.in_features == 2 * 64
    names = [type(m).__name__ for m in encoder.convs]
    assert names == ["Conv2d", "ReLU", "MaxPool2d"] * 2 + ["Conv2d", "ReLU", "Conv2d"]
    # two layers: the first pooled (16x16 stays at least 8 wide), never the last, which has no ReLU
    two = CNMP(CNMPConfig(sm_dim=2, image_shape=(32, 32, 3), conv_channels=[8, 16], image_head="keypoints"))
    assert [type(m).__name__ for m in two.image_encoder.convs] == ["Conv2d", "ReLU", "MaxPool2d", "Conv2d"]
    assert two.image_encoder.grid.shape == (16 * 16, 2)


def test_a_keypoint_reports_the_image_position_of_its_channels_peak():
    config = CNMPConfig(
        sm_dim=2, image_shape=(8, 8), conv_channels=[1], image_features=2, image_head="keypoints"
    )
    encoder = CNMP(config).image_encoder
    with torch.no_grad():  # the conv passes the image through, scaled; the head passes (x, y) through
        encoder.convs[0].weight.zero_()
        encoder.convs[0].weight[0, 0, 1, 1] = 100.0
        encoder.convs[0].bias.zero_()
        encoder.head.weight.copy_(torch.eye(2))
        encoder.head.bias.zero_()
    image = torch.zeros(1, 8, 8, dtype=torch.uint8)
    image[0, 6, 1] = 255  # row 6 (y), column 1 (x)
    with torch.no_grad():
        xy = encoder(image)[0]
    assert torch.allclose(xy, torch.tensor([-1 + 2 / 7, -1 + 12 / 7]), atol=1e-3)


def test_too_small_an_image_for_the_pooling_layers_is_refused():
    with pytest.raises(ValueError, match="too small"):
        CNMP(CNMPConfig(sm_dim=2, image_shape=(8, 8)))


def test_a_sample_without_observations_predicts_from_its_context_alone():
    net = model()
    x = inputs()
    x["obs_mask"] = torch.zeros(2, 4)
    with torch.no_grad():
        mu, sigma = run(net, **x)
        changed = dict(x, obs_y=x["obs_y"] + 10.0)
        assert torch.isfinite(mu).all() and torch.isfinite(sigma).all()
        torch.testing.assert_close(run(net, **changed)[0], mu)  # the masked slots do not matter
        other_params = dict(x, params=x["params"] + 1.0)
        assert (run(net, **other_params)[0] - mu).abs().max() > 1e-4  # gamma does


def test_beta_nll_with_beta_one_gives_mu_the_gradient_of_squared_error_whatever_sigma():
    from cnmp_cli.model.losses import gaussian_nll

    target = torch.tensor([[[1.0, -2.0]]])
    grads = []
    for s in (0.1, 3.0):
        mu = torch.zeros(1, 1, 2, requires_grad=True)
        gaussian_nll(mu, torch.full((1, 1, 2), s), target, beta=1.0).backward()
        grads.append(mu.grad.clone())
    torch.testing.assert_close(grads[0], grads[1])
    torch.testing.assert_close(grads[0], -target / 2)  # d/dmu of mean((mu - y)^2 / 2)
    mu = torch.zeros(1, 1, 2, requires_grad=True)
    gaussian_nll(mu, torch.full((1, 1, 2), 3.0), target).backward()  # plain NLL: damped by 1/sigma^2
    torch.testing.assert_close(mu.grad, -target / 2 / 9.0)


def _bends(layer: torch.nn.Linear) -> torch.Tensor:
    """Where each unit of a first layer bends in t, with the other inputs at 0: -b / w_t."""
    return -layer.bias.detach() / layer.weight.detach()[:, 0]


def test_time_init_bends_every_first_layer_unit_inside_the_phase_range():
    spread = model()  # the default time_init
    default = model(time_init=0.0)
    for net, layers in ((spread, "both"), (default, "torch")):
        for layer in (net.encoder[0], net.query[0]):
            inside = ((_bends(layer) >= 0) & (_bends(layer) <= 1)).float().mean()
            if layers == "both":
                assert inside == 1.0
            else:  # PyTorch's init bends few units inside [0, 1]
                assert inside < 0.5


def test_value_init_gives_every_encoder_unit_a_steep_kink_where_the_values_lie():
    """With model.value_init the first encoder layer's units switch within the standardized values: each
    unit's pre-activation changes sign over values drawn from N(0, 1), its slope in the values is steep,
    and its kink is moved to a point u ~ N(0, 1) (the bias shifted by -w . u: the shift per unit of |w|
    has std 1). The weights on t are those of the default model."""
    g = torch.Generator().manual_seed(2)
    values = torch.randn(2000, 3, generator=g)
    row = torch.cat([torch.rand(2000, 1, generator=g), values, torch.ones(2000, 3), torch.zeros(2000, 2)], 1)
    steep, default = model(value_init=10.0).encoder[0], model().encoder[0]
    with torch.no_grad():
        pre = row @ steep.weight.T + steep.bias
        w = steep.weight[:, 1:4]
        shift = (steep.bias - default.bias) / w.norm(dim=1)
    switching = ((pre > 0).any(0) & (pre < 0).any(0)).float().mean()
    assert switching > 0.95 and w.abs().median() > 3.0
    assert default.weight[:, 1:4].abs().max() < 0.5  # PyTorch's shallow init
    assert 0.7 < float(shift.std()) < 1.3
    torch.testing.assert_close(steep.weight[:, 0], default.weight[:, 0])


def _fit_error(time_init: float, steps: int = 300) -> float:
    """Mean absolute error of a CNMP fitted by MSE to one trajectory with a fast segment (a step of
    width 0.02 in phase on a slow sine), conditioned on its start."""
    torch.manual_seed(0)
    net = CNMP(CNMPConfig(sm_dim=1, hidden=64, latent=32, time_init=time_init))
    t = torch.linspace(0, 1, 200).reshape(1, -1, 1)
    y = torch.tanh((t - 0.6) / 0.02) + 0.5 * torch.sin(2 * math.pi * t)
    batch = Batch(t[:, :1], y[:, :1], torch.ones(1, 1, 1), torch.ones(1, 1), t)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(steps):
        loss = ((net(batch)[0] - y) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return float((net(batch)[0] - y).abs().mean())


def test_time_init_fits_a_fast_segment_that_the_default_init_leaves_coarse():
    spread, default = _fit_error(10.0), _fit_error(0.0)
    assert spread < 0.02
    assert spread < default / 3
