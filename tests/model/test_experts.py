"""``model.experts=K``: K query networks over one encoder and a gate; the thesis's CNMP at K = 1."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cnmp_cli.model.cnmp import CNMP, Batch, CNMPConfig
from cnmp_cli.model.frozen import FrozenExperts
from cnmp_cli.model.losses import expert_loss, gaussian_nll


def _batch(config: CNMPConfig, b: int = 6, n: int = 3, m: int = 9, seed: int = 0) -> Batch:
    gen = torch.Generator().manual_seed(seed)
    D = config.sm_dim
    mask = (torch.rand(b, n, D, generator=gen) < 0.8).float()
    return Batch(
        torch.rand(b, n, 1, generator=gen),
        torch.randn(b, n, D, generator=gen) * mask,
        mask,
        torch.ones(b, n),
        torch.rand(b, m, 1, generator=gen),
        torch.randn(b, config.param_dim, generator=gen) if config.param_dim else None,
        target_y=torch.randn(b, m, D, generator=gen),
    )


def test_one_expert_is_the_thesis_network_with_its_weights_names_and_loss():
    torch.manual_seed(0)
    config = CNMPConfig(sm_dim=2)
    net = CNMP(config)
    assert not hasattr(net, "gate") and all(k.startswith(("encoder.", "query.")) for k in net.state_dict())
    batch = _batch(config)
    mu, sigma, log_probs = net(batch, experts=True)
    assert mu.shape == (6, 1, 9, 2) and torch.equal(log_probs, torch.zeros(6, 1))
    for kind in ("mixture", "cnep"):
        loss = expert_loss(mu, sigma, log_probs, batch.target_y, beta=0.5, kind=kind)
        assert torch.allclose(loss, gaussian_nll(*net(batch), batch.target_y, 0.5), atol=1e-6)


def test_the_prediction_follows_the_most_probable_expert_of_each_sample():
    torch.manual_seed(1)
    config = CNMPConfig(sm_dim=2, param_dim=1, experts=3, hidden=32, latent=16)
    net = CNMP(config).eval()
    batch = _batch(config, b=12)
    with torch.no_grad():  # a decided gate, centred on the batch's r, so that the samples differ
        context = net.context(12, batch.params, None)
        r_i = net.encode(batch.obs_t, batch.obs_y, batch.obs_dim_mask, context)
        r = net.aggregate(r_i, batch.obs_t, batch.obs_mask, batch.query_t)[:, 0]
        net.gate.weight.mul_(200)
        net.gate.bias.copy_(-(r.mean(0) @ net.gate.weight.T))
        mu_k, sigma_k, log_probs = net(batch, experts=True)
        mu, sigma = net(batch)
    probs = log_probs.exp()
    chosen = probs.argmax(-1)
    assert probs.shape == (12, 3) and torch.allclose(probs.sum(-1), torch.ones(12))
    assert len(set(chosen.tolist())) > 1  # the samples do not all pick one expert
    assert torch.equal(mu, mu_k[torch.arange(12), chosen]) and torch.equal(
        sigma, sigma_k[torch.arange(12), chosen]
    )
    assert not torch.allclose(mu_k[:, 0], mu_k[:, 1])  # the experts are different networks


@pytest.mark.parametrize("n_obs", [0, 1, 4])
def test_the_frozen_experts_predict_what_the_network_predicts_with_its_gate(n_obs):
    torch.manual_seed(2)
    config = CNMPConfig(sm_dim=3, param_dim=2, experts=4, hidden=32, latent=16)
    net = CNMP(config).eval()
    with torch.no_grad():
        net.gate.weight.mul_(5)
    batch = _batch(config, b=1, n=max(n_obs, 1), m=20, seed=3)
    batch.obs_mask = torch.ones(1, max(n_obs, 1)) if n_obs else torch.zeros(1, 1)
    with torch.no_grad():
        mu_k, sigma_k, log_probs = net(batch, experts=True)
    probs = log_probs.exp()
    frozen = FrozenExperts(net)
    conditioning = frozen.condition(batch.params[0].numpy())
    if n_obs:
        conditioning.add_many(
            batch.obs_t[0, :, 0].numpy(), batch.obs_y[0].numpy(), batch.obs_dim_mask[0].numpy()
        )
    mu, sigma, p = conditioning.predict(batch.query_t[0, :, 0].numpy())
    np.testing.assert_allclose(mu, mu_k[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(sigma, sigma_k[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(p, probs[0].numpy(), atol=1e-6)


def test_an_observation_added_and_removed_moves_every_expert_and_the_gate_alike():
    torch.manual_seed(4)
    config = CNMPConfig(sm_dim=2, experts=2, hidden=32, latent=16)
    net = CNMP(config).eval()
    conditioning = FrozenExperts(net).condition(np.zeros(0, dtype=np.float32))
    query = np.linspace(0, 1, 12, dtype=np.float32)
    conditioning.add(0.1, np.array([0.3, -0.2], dtype=np.float32), np.ones(2, dtype=np.float32))
    before = conditioning.predict(query)
    handle = conditioning.add(0.6, np.array([1.0, 0.5], dtype=np.float32), np.ones(2, dtype=np.float32))
    during = conditioning.predict(query)
    conditioning.remove(handle)
    after = conditioning.predict(query)
    assert not np.allclose(before[2], during[2]) and not np.allclose(before[0], during[0])
    for a, b in zip(before, after, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-6)


@pytest.mark.parametrize("suffix", [".onnx", ".pt2"])
def test_an_export_of_experts_computes_every_expert_the_gate_and_the_chosen_one(tmp_path, suffix):
    """ONNX (in onnxruntime) and torch.export (.pt2, loaded back): the chosen expert's mu and sigma, every
    expert's, and the gate's probabilities, as the network computes them; the JSON names the outputs."""
    import json

    from cnmp_cli.data.format import Channel
    from cnmp_cli.model.export import example_inputs, export_program, input_names
    from cnmp_cli.model.normalizer import Normalizer
    from cnmp_cli.model.spec import ModelSpec

    torch.manual_seed(5)
    config = CNMPConfig(sm_dim=2, experts=3, hidden=32, latent=16)
    net = CNMP(config).eval()
    with torch.no_grad():
        net.gate.weight.mul_(50)
    norm = Normalizer.fit(np.random.default_rng(0).normal(size=(50, 2)), np.array([0, 1, 2]), None)
    spec = ModelSpec(config, [Channel("x", 1, "motor"), Channel("y", 1, "motor")], [], None, norm)
    out = export_program(net, spec, tmp_path / f"experts{suffix}")
    names = ["mu", "sigma", "expert_mu", "expert_sigma", "expert_probs"]
    assert json.loads(out.with_suffix(".json").read_text())["outputs"] == names
    inputs = example_inputs(net, batch=8, n=3, m=25)
    if suffix == ".onnx":
        onnxruntime = pytest.importorskip("onnxruntime")
        session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
        feed = {name: x.numpy() for name, x in zip(input_names(net), inputs, strict=True) if x is not None}
        got = session.run(names, feed)
    else:
        with torch.no_grad():
            got = [x.numpy() for x in torch.export.load(str(out)).module()(*inputs)]
    with torch.no_grad():
        want_mu, want_sigma = net(Batch(*inputs))
        mu_k, sigma_k, log_probs = net(Batch(*inputs), experts=True)
    assert len(set(log_probs.argmax(-1).tolist())) > 1  # the samples choose different experts
    for value, want in zip(got, [want_mu, want_sigma, mu_k, sigma_k, log_probs.exp()], strict=True):
        np.testing.assert_allclose(value, want.numpy(), atol=1e-5)


def test_the_loop_keeps_its_expert_until_another_leads_by_the_hysteresis():
    from cnmp_cli.execute import LoopPolicy

    policy = LoopPolicy(expert_hysteresis=0.1)
    assert policy.next_expert(np.array([0.2, 0.7, 0.1]), None) == 1  # the first tick: the most probable
    assert policy.next_expert(np.array([0.52, 0.48]), 1) == 1  # a close lead does not switch
    assert policy.next_expert(np.array([0.65, 0.35]), 1) == 0  # a clear one does


def _spec(config: CNMPConfig):
    from cnmp_cli.data.format import Channel
    from cnmp_cli.model.normalizer import Normalizer
    from cnmp_cli.model.spec import ModelSpec

    channels = [Channel(f"c{i}", 1, "motor") for i in range(config.sm_dim)]
    norm = Normalizer.fit(
        np.random.default_rng(0).normal(size=(50, config.sm_dim)), np.arange(config.sm_dim + 1), None
    )
    return ModelSpec(config, channels, [], None, norm)


def test_the_frozen_experts_take_an_extra_observation_and_a_local_width_as_the_network_does():
    torch.manual_seed(6)
    config = CNMPConfig(sm_dim=2, experts=3, hidden=32, latent=16, sigma_lw=0.2)
    net = CNMP(config).eval()
    with torch.no_grad():
        net.gate.weight.mul_(5)
    batch = _batch(config, b=1, n=4, m=15, seed=7)
    with torch.no_grad():
        mu_k, sigma_k, log_probs = net(batch, experts=True)
    conditioning = FrozenExperts(net).condition(np.zeros(0, dtype=np.float32))
    observed = [x[0].numpy() for x in (batch.obs_t[..., 0], batch.obs_y, batch.obs_dim_mask)]
    conditioning.add_many(*(x[:3] for x in observed))  # the fourth: counted in the call only (below)
    query = batch.query_t[0, :, 0].numpy()
    handle = conditioning.add(float(observed[0][3]), observed[1][3], observed[2][3])
    mu, sigma, p = conditioning.predict(query, sigma_lw=0.2)
    np.testing.assert_allclose(mu, mu_k[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(sigma, sigma_k[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(p, log_probs[0].exp().numpy(), atol=1e-6)
    conditioning.remove(handle)
    extra = conditioning.encode(float(observed[0][3]), observed[1][3], observed[2][3])
    np.testing.assert_allclose(conditioning.probabilities(extra), p, atol=1e-6)  # the gate counts it once


def test_a_confidently_wrong_gate_still_learns_from_the_responsibilities():
    """The gate's cross-entropy is on log-probabilities: p = e^-30 on the right expert still moves it."""
    target = torch.zeros(1, 4, 1)
    mu = torch.stack([torch.full((1, 4, 1), 5.0), torch.zeros(1, 4, 1)], dim=1)  # expert 1 is right
    sigma = torch.ones(1, 2, 4, 1)
    logits = torch.tensor([[30.0, 0.0]], requires_grad=True)
    expert_loss(mu, sigma, torch.log_softmax(logits, -1), target).backward()
    assert logits.grad[0, 0] > 0.5 and logits.grad[0, 1] < -0.5


def test_an_ensemble_of_experts_matches_each_members_experts_to_the_first_members_modes():
    """A member whose experts are the first's in another order, each changed a little, joins each of the
    first's modes with the expert that is that mode's: each ensemble mode is the mean of the two members'
    (with the unchanged copy exactly the first's, with its probabilities); members of another K are one
    error."""
    import copy

    from cnmp_cli.errors import CnmpError
    from cnmp_cli.predict import Ensemble, Observation, Predictor

    torch.manual_seed(7)
    config = CNMPConfig(sm_dim=2, experts=3, hidden=32, latent=16)
    net = CNMP(config).eval()
    with torch.no_grad():
        net.gate.weight.mul_(20)  # a gate that prefers one expert clearly
    spec = _spec(config)
    one = Predictor(net, spec)
    seen = [Observation(0.3, {"c0": np.array([0.5]), "c1": np.array([-1.0])})]
    alone = one.predict(seen, 40)
    assert len(set(np.round(alone.expert_probs, 6))) == 3  # three distinct modes to match
    order = [2, 0, 1]
    for noise in (0.0, 0.01):
        swapped = copy.deepcopy(net)
        swapped.query = torch.nn.ModuleList([copy.deepcopy(net.query[k]) for k in order])
        with torch.no_grad():
            swapped.gate.weight.copy_(net.gate.weight[order])
            swapped.gate.bias.copy_(net.gate.bias[order])
            for param in swapped.parameters():
                param.add_(noise * torch.randn_like(param))
        other = Predictor(swapped, spec)
        both = Ensemble([one, other]).predict(seen, 40)
        theirs = other.predict(seen, 40).expert_means[[order.index(k) for k in range(3)]]  # in one's order
        np.testing.assert_allclose(both.expert_means, (alone.expert_means + theirs) / 2, atol=1e-6)
        assert (noise == 0) == np.allclose(theirs, alone.expert_means, atol=1e-5)  # changed: a true mean
        np.testing.assert_allclose(both.expert_probs.sum(), 1.0)
        assert both.expert == alone.expert and np.allclose(both.mean, both.expert_means[both.expert])
        if noise == 0:
            np.testing.assert_allclose(both.expert_stds, alone.expert_stds, atol=1e-5)
            np.testing.assert_allclose(both.expert_probs, alone.expert_probs, atol=1e-6)
    plain_config = CNMPConfig(sm_dim=2, hidden=32, latent=16)
    plain = Predictor(CNMP(plain_config), _spec(plain_config))
    with pytest.raises(CnmpError, match="expected members of one model.experts"):
        Ensemble([one, plain])


def test_an_ensemble_assigns_each_members_expert_to_one_mode_only():
    """Two experts both nearer mode 0 than mode 1 are still one each (the nearest alone would give both to
    mode 0); a NaN expert goes where it costs least, never twice."""
    from cnmp_cli.predict.predictor import match_modes

    modes = np.array([0.0, 1.0])[:, None, None] * np.ones((2, 5, 1))
    means = np.array([0.2, 0.1])[:, None, None] * np.ones((2, 5, 1))
    assert match_modes(modes, means, np.ones(1)).tolist() == [1, 0]  # 0.1 to mode 0, 0.2 to mode 1
    means[0] = np.nan
    assert sorted(match_modes(modes, means, np.ones(1)).tolist()) == [0, 1]


def test_the_entropy_terms_stay_finite_where_a_gate_never_picks_an_expert():
    """An expert whose probability underflows to 0 in every sample leaves the batch entropy finite."""
    target = torch.zeros(2, 3, 1)
    mu, sigma = torch.zeros(2, 3, 3, 1), torch.ones(2, 3, 3, 1)
    logits = torch.tensor([[0.0, 0.0, -1e4], [0.0, 1.0, -1e4]], requires_grad=True)
    loss = expert_loss(mu, sigma, torch.log_softmax(logits, -1), target, 0.0, 1.0, 1.0, "cnep")
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(logits.grad).all()


def test_the_memory_check_counts_every_experts_query_network():
    import os

    from cnmp_cli.config import TrainerConfig
    from cnmp_cli.errors import CnmpError
    from cnmp_cli.train import check_fits_memory

    have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    one = CNMPConfig(sm_dim=2, hidden=64, latent=64, encoder_layers=1, query_layers=1)
    units = 64 * 2 + 64  # one expert's hidden units per observation or target, and r
    trainer = TrainerConfig(batch_size=int(have / 2 / (4 * 3 * 21 * units)), n_max=5, n_targets=16)
    check_fits_memory(one, trainer)  # about half the memory: it fits
    with pytest.raises(CnmpError, match="model.experts=8"):
        check_fits_memory(one.model_copy(update={"experts": 8}), trainer)


def test_a_checkpoint_saved_before_the_experts_loads_and_predicts_as_it_did():
    """``checkpoint-6afd03a``: a small obstacle2d run trained and saved by the tree before ``model.experts``
    (6afd03a), with the predictions that tree made from it. Loaded here it is a model of one expert with the
    same weights and predicts the same (0.0 apart on the machine that made it; 1e-6 leaves room for another
    CPU's rounding in BLAS)."""
    from pathlib import Path

    from safetensors.torch import load_file

    from cnmp_cli.predict import Observation, Predictor

    folder = Path(__file__).parent / "checkpoint-6afd03a"
    predictor = Predictor.load(folder)
    assert predictor.spec.config.experts == 1 and not hasattr(predictor.model, "gate")
    saved = {k.removeprefix("model."): v for k, v in load_file(folder / "model.safetensors").items()}
    state = predictor.model.state_dict()
    assert set(state) == set(saved) and all(torch.equal(state[k], saved[k]) for k in saved)
    want = np.load(folder / "predictions.npz")
    t = np.linspace(0, 1, 50)
    conditions = [
        [Observation(0.3, {"x": np.array([0.3]), "y": np.array([0.2])})],
        [
            Observation(0.0, {"x": np.array([0.0]), "y": np.array([0.0])}),
            Observation(1.0, {"x": np.array([1.0]), "y": np.array([0.1])}),
        ],
    ]
    for i, observed in enumerate(conditions):
        p = predictor.predict(observed, t)
        assert p.expert_probs is None
        np.testing.assert_allclose(p.mean, want[f"mean_{i}"], rtol=0, atol=1e-6)
        np.testing.assert_allclose(p.std, want[f"std_{i}"], rtol=0, atol=1e-6)
