"""The frozen inference path computes what the training model computes, and conditions incrementally."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cnmp_cli.model.cnmp import CNMP, Batch, CNMPConfig
from cnmp_cli.model.frozen import FrozenCNMP


def _random_case(config: CNMPConfig, n: int, m: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    D = config.sm_dim
    obs_t = torch.rand(1, n, 1, generator=gen)
    obs_mask_dims = (torch.rand(1, n, D, generator=gen) < 0.7).float()
    obs_y = torch.randn(1, n, D, generator=gen) * obs_mask_dims
    query_t = torch.rand(1, m, 1, generator=gen)
    params = torch.randn(1, config.param_dim, generator=gen) if config.param_dim else None
    image = None
    if config.image_shape:
        image = torch.randint(0, 256, (1, *config.image_shape), generator=gen, dtype=torch.uint8)
    return obs_t, obs_y, obs_mask_dims, query_t, params, image


@pytest.mark.parametrize(
    "config",
    [
        CNMPConfig(sm_dim=2),
        CNMPConfig(sm_dim=7, param_dim=2, hidden=64, latent=32, query_layers=3),
        CNMPConfig(sm_dim=3, image_shape=(16, 16, 3), conv_channels=[4, 8], image_features=8),
        CNMPConfig(
            sm_dim=3,
            image_shape=(32, 32, 3),
            conv_channels=[4, 8, 8],
            image_features=8,
            image_head="keypoints",
        ),
        CNMPConfig(sm_dim=1, sigma_lw=0.1),
        CNMPConfig(sm_dim=3, prior="shifted"),
        CNMPConfig(sm_dim=2, prior="shifted", sigma_lw=0.2),
    ],
)
@pytest.mark.parametrize("m", [3, 600])  # 600 takes the hinge table path
def test_the_frozen_model_matches_the_training_model_within_1e_5(config, m):
    torch.manual_seed(0)
    model = CNMP(config).eval()
    obs_t, obs_y, dims, query_t, params, image = _random_case(config, n=5, m=m)
    with torch.no_grad():
        mu, sigma = model(Batch(obs_t, obs_y, dims, torch.ones(1, 5), query_t, params, image))
    frozen = FrozenCNMP(model)
    cond = frozen.condition(
        frozen.context(
            params[0].numpy() if params is not None else None, image[0].numpy() if image is not None else None
        )
    )
    for i in range(5):
        cond.add(float(obs_t[0, i, 0]), obs_y[0, i].numpy(), dims[0, i].numpy())
    f_mu, f_sigma = cond.predict(query_t[0, :, 0].numpy(), sigma_lw=config.sigma_lw)
    assert np.abs(f_mu - mu[0].numpy()).max() < 1e-5
    assert np.abs(f_sigma - sigma[0].numpy()).max() < 1e-5
    again, _ = cond.predict(query_t[0, :, 0].numpy(), sigma_lw=config.sigma_lw)  # cached tables
    assert np.abs(again - mu[0].numpy()).max() < 1e-5


@pytest.mark.parametrize("prior", ["none", "shifted"])
def test_adding_removing_and_a_transient_observation_equal_conditioning_from_scratch(prior):
    torch.manual_seed(1)
    model = CNMP(CNMPConfig(sm_dim=4, prior=prior)).eval()
    frozen = FrozenCNMP(model)
    obs_t, obs_y, dims, query_t, _, _ = _random_case(model.config, n=6, m=20, seed=3)
    rows = [(float(obs_t[0, i, 0]), obs_y[0, i].numpy(), dims[0, i].numpy()) for i in range(6)]
    q = query_t[0, :, 0].numpy()

    def scratch(indices):
        cond = frozen.condition(frozen.context(None, None))
        for i in indices:
            cond.add(*rows[i])
        return cond.predict(q)[0]

    live = frozen.condition(frozen.context(None, None))
    handles = [live.add(*row) for row in rows[:4]]
    live.remove(handles[1])
    np.testing.assert_allclose(live.predict(q)[0], scratch([0, 2, 3]), atol=1e-5)
    extra = live.encode(*rows[5])
    transient = live.predict(q, extra=extra, extra_values=rows[5])[0]
    np.testing.assert_allclose(transient, scratch([0, 2, 3, 5]), atol=1e-5)
    if prior == "shifted":  # its values are part of the prediction
        with pytest.raises(ValueError, match="extra observation's values"):
            live.predict(q, extra=extra)
    np.testing.assert_allclose(live.predict(q)[0], scratch([0, 2, 3]), atol=1e-5)  # extra was not kept
    for h in (handles[0], handles[2], handles[3]):
        live.remove(h)
    with torch.no_grad():  # no observation at all: r = 0, as in the training model
        mu, _ = model(Batch(obs_t[:, :1], obs_y[:, :1], dims[:, :1], torch.zeros(1, 1), query_t))
    np.testing.assert_allclose(live.predict(q)[0], mu[0].numpy(), atol=1e-5)


@pytest.mark.parametrize("prior", ["none", "shifted"])
def test_batched_prediction_equals_one_trajectory_at_a_time(prior):
    torch.manual_seed(2)
    model = CNMP(CNMPConfig(sm_dim=3, param_dim=2, prior=prior)).eval()
    frozen = FrozenCNMP(model)
    rng = np.random.default_rng(0)
    t, y, ctx = rng.random((4, 5)), rng.standard_normal((4, 5, 3)), rng.standard_normal((4, 2))
    q = np.linspace(0, 1, 40)
    mu, sigma = frozen.predict_batch(t, y, np.ones_like(y), ctx.astype(np.float32), q)
    for b in range(4):
        cond = frozen.condition(frozen.context(ctx[b], None))
        cond.add_many(t[b], y[b].astype(np.float32), np.ones((5, 3), dtype=np.float32))
        one_mu, one_sigma = cond.predict(q)
        np.testing.assert_allclose(mu[b], one_mu, atol=1e-5)
        np.testing.assert_allclose(sigma[b], one_sigma, atol=1e-5)


def test_query_times_outside_zero_one_and_a_cached_table_stay_exact():
    """The hinge table covers [0, 1] (and any wider query range); queries beyond it rebuild it."""
    torch.manual_seed(4)
    model = CNMP(CNMPConfig(sm_dim=2)).eval()
    frozen = FrozenCNMP(model)
    obs_t, obs_y, dims, _, _, _ = _random_case(model.config, n=3, m=1, seed=5)
    cond = frozen.condition(frozen.context(None, None))
    cond.add_many(obs_t[0, :, 0].numpy(), obs_y[0].numpy(), dims[0].numpy())
    for q in (np.linspace(0, 1, 50), np.linspace(-0.5, 1.5, 300), np.linspace(0.2, 0.3, 20)):
        with torch.no_grad():
            mu, sigma = model(
                Batch(
                    obs_t, obs_y, dims, torch.ones(1, 3), torch.tensor(q, dtype=torch.float32)[None, :, None]
                )
            )
        f_mu, f_sigma = cond.predict(q)
        assert np.abs(f_mu - mu[0].numpy()).max() < 1e-5
        assert np.abs(f_sigma - sigma[0].numpy()).max() < 1e-5


@pytest.mark.parametrize("layer", ["query.0.bias", "encoder.0.weight"])
@pytest.mark.parametrize("m", [3, 200])  # the direct path and the hinge table
def test_a_nan_weight_reaches_every_output_as_in_the_training_model(layer, m):
    torch.manual_seed(6)
    model = CNMP(CNMPConfig(sm_dim=2)).eval()
    with torch.no_grad():
        model.get_parameter(layer).view(-1)[0] = float("nan")
    frozen = FrozenCNMP(model)
    cond = frozen.condition(frozen.context(None, None))
    cond.add(0.2, np.ones(2, dtype=np.float32), np.ones(2, dtype=np.float32))
    mu, sigma = cond.predict(np.linspace(0, 1, m))
    assert np.isnan(mu).all() and np.isnan(sigma).all()


def test_no_query_times_give_empty_predictions_also_after_the_table_is_cached():
    torch.manual_seed(1)
    frozen = FrozenCNMP(CNMP(CNMPConfig(sm_dim=2)).eval())
    cond = frozen.condition(frozen.context(None, None))
    cond.add(0.3, np.ones(2, dtype=np.float32), np.ones(2, dtype=np.float32))
    for _ in range(2):  # the second time from the cached hinge table
        mu, sigma = cond.predict(np.zeros(0))
        assert mu.shape == sigma.shape == (0, 2)
        assert cond.predict(np.linspace(0, 1, 50))[0].shape == (50, 2)


@pytest.mark.parametrize("swap", ["gelu", "layernorm"])
def test_a_layer_the_kernels_cannot_run_is_refused_not_skipped(swap):
    model = CNMP(CNMPConfig(sm_dim=2)).eval()
    seq = model.query if swap == "gelu" else model.encoder
    index = 1  # the ReLU after the first layer
    seq[index] = torch.nn.GELU() if swap == "gelu" else torch.nn.LayerNorm(model.config.hidden)
    with pytest.raises(ValueError, match="Linear layers with ReLU between them, not"):
        FrozenCNMP(model)
