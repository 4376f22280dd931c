"""``cnmp bench inference``: the frozen predictor against eager torch, the control tick, the image context,
the checkpoint load, and the time against observations and query points."""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from cnmp_cli.bench.figure import Figure, timed
from cnmp_cli.model.cnmp import CNMP, Batch, CNMPConfig
from cnmp_cli.model.frozen import FrozenCNMP, FrozenExperts


# --- inference -------------------------------------------------------------------------------------------
def _model(sm_dim: int = 9, param_dim: int = 2, seed: int = 0) -> CNMP:
    torch.manual_seed(seed)
    # PyTorch's initialization, the model that the committed inference figures were measured on: the
    # default model.time_init places every first-layer bend inside [0, 1], as training does anyway
    return CNMP(CNMPConfig(sm_dim=sm_dim, param_dim=param_dim, time_init=0.0)).eval()


def _observations(rng: np.random.Generator, n: int, sm_dim: int):
    return rng.random(n).astype(np.float32), rng.standard_normal((n, sm_dim)).astype(np.float32)


def _eager(model: CNMP, obs_t: np.ndarray, obs_y: np.ndarray, query: np.ndarray, params: np.ndarray):
    """The per-call torch baseline: numpy in, one forward under no_grad, numpy out."""
    with torch.no_grad():
        n = len(obs_t)
        mu, sigma = model(
            Batch(
                torch.from_numpy(obs_t)[None, :, None],
                torch.from_numpy(obs_y)[None],
                torch.ones(1, n, obs_y.shape[1]),
                torch.ones(1, n),
                torch.from_numpy(query)[None, :, None],
                torch.from_numpy(params)[None],
            )
        )
        return mu[0].numpy(), sigma[0].numpy()


def _frozen(net: FrozenCNMP, obs_t, obs_y, query, params):
    cond = net.condition(net.context(params, None))
    cond.add_many(obs_t, obs_y, np.ones_like(obs_y))
    return cond.predict(query)


def expert_rows(repeats: int, inner: int, one: FrozenCNMP, params, obs_t, obs_y, query) -> list[Figure]:
    """A model of K = 2 and 4 experts (``model.experts``), frozen, against the one-expert model ``one`` of
    the same size in the same run: a 200-step trajectory and a control tick."""
    D = one.sm_dim
    ones = np.ones(D, dtype=np.float32)
    now_y = np.random.default_rng(1).standard_normal(D).astype(np.float32)
    next_t = np.array([0.51], dtype=np.float32)

    def tick(net) -> Callable[[], object]:
        live = net.condition(net.context(params, None))
        live.add_many(obs_t, obs_y, np.ones_like(obs_y))
        return lambda: live.predict(next_t, extra=live.encode(0.5, now_y, ones))

    figures = []
    for k in (2, 4):
        torch.manual_seed(0)
        experts = FrozenExperts(CNMP(CNMPConfig(sm_dim=D, param_dim=2, time_init=0.0, experts=k)).eval())
        figures.append(
            Figure(
                f"experts K={k}: 200-step trajectory from 5 observations",
                "s",
                timed(lambda net=experts: _frozen(net, obs_t, obs_y, query, params), repeats, inner),
                "one expert (K=1)",
                timed(lambda: _frozen(one, obs_t, obs_y, query, params), repeats, inner),
            )
        )
        figures.append(
            Figure(
                f"experts K={k}: control tick",
                "s",
                timed(tick(experts), repeats, inner * 5),
                "one expert (K=1)",
                timed(tick(one), repeats, inner * 5),
            )
        )
    return figures


def bench_inference(repeats: int = 7, quick: bool = False) -> tuple[list[Figure], dict]:
    """The inference figures and the scaling curves (for ``plot_scaling``)."""
    rng = np.random.default_rng(0)
    model = _model()
    net = FrozenCNMP(model)
    D = model.config.sm_dim
    params = rng.standard_normal(2).astype(np.float32)
    obs_t, obs_y = _observations(rng, 5, D)
    query = np.linspace(0, 1, 200, dtype=np.float32)
    inner = 20 if quick else 200
    mu_e, _ = _eager(model, obs_t, obs_y, query, params)
    mu_f, _ = _frozen(net, obs_t, obs_y, query, params)
    max_diff = float(np.abs(mu_e - mu_f).max())
    figures = [
        Figure(
            "200-step trajectory from 5 observations",
            "s",
            timed(lambda: _frozen(net, obs_t, obs_y, query, params), repeats, inner),
            "eager torch per call",
            timed(lambda: _eager(model, obs_t, obs_y, query, params), repeats, inner),
            note=f"max |frozen - torch| {max_diff:.1e}",
        )
    ]
    # one control tick: 5 fixed observations, add the current one, query t + dt
    live = net.condition(net.context(params, None))
    ones = np.ones(D, dtype=np.float32)
    for t, y in zip(obs_t, obs_y, strict=True):
        live.add(float(t), y, ones)
    now_y = rng.standard_normal(D).astype(np.float32)
    next_t = np.array([0.51], dtype=np.float32)
    tick_t = np.append(obs_t, np.float32(0.5))
    tick_y = np.vstack([obs_y, now_y])
    figures.append(
        Figure(
            "control tick (add the current observation, query the next step)",
            "s",
            timed(lambda: live.predict(next_t, extra=live.encode(0.5, now_y, ones)), repeats, inner * 5),
            "eager torch per call",
            timed(lambda: _eager(model, tick_t, tick_y, next_t, params), repeats, inner),
        )
    )
    figures += predictor_ticks(repeats, inner * 5)
    figures += expert_rows(repeats, inner, net, params, obs_t, obs_y, query)
    figures.append(image_context(repeats, inner))
    figures.append(checkpoint_load(repeats, max(1, inner // 10)))
    # 1000 trajectories: one batched frozen pass vs one eager call each
    B = 100 if quick else 1000
    bt = rng.random((B, 5)).astype(np.float32)
    by = rng.standard_normal((B, 5, D)).astype(np.float32)
    bp = rng.standard_normal((B, 2)).astype(np.float32)
    ones_b = np.ones_like(by)

    def one_by_one():
        for i in range(B):
            _eager(model, bt[i], by[i], query, bp[i])

    figures.append(
        Figure(
            f"{B} trajectories of 200 steps, batched",
            "trajectories/s",
            [
                B / s
                for s in timed(lambda: net.predict_batch(bt, by, ones_b, bp, query), max(3, repeats // 2), 1)
            ],
            "eager torch, one call each",
            [B / s for s in timed(one_by_one, max(3, repeats // 2), 1)],
            higher_is_better=True,
        )
    )
    curves: dict[str, dict[str, list[float]]] = {"observations": {}, "queries": {}}
    sizes_obs = [1, 2, 5, 10, 20, 50, 100]
    sizes_q = [10, 30, 100, 300, 1000, 3000, 10000]
    paths = {"frozen": (_frozen, net), "eager": (_eager, model)}

    def curve_point(key: str, name: str, t_, y_, q_, reps: int) -> None:
        fn, target = paths[name]
        seconds = timed(lambda: fn(target, t_, y_, q_, params), 3, reps)
        curves[key].setdefault(name, []).append(float(np.median(seconds)))

    for n in sizes_obs:
        t_n, y_n = _observations(rng, n, D)
        for name in paths:
            curve_point("observations", name, t_n, y_n, query, inner // 4 or 1)
    for m in sizes_q:
        q_m = np.linspace(0, 1, m, dtype=np.float32)
        for name in paths:
            curve_point("queries", name, obs_t, obs_y, q_m, max(1, (inner // 4) * 200 // m))
    curves["observations"]["sizes"] = sizes_obs
    curves["queries"]["sizes"] = sizes_q
    return figures, curves


def predictor_ticks(repeats: int, inner: int, members: int = 3) -> list[Figure]:
    """A control tick as ``cnmp execute`` runs it (``Conditioned.predict`` in the user's units, the current
    observation counted in the call) with a γ trend (``model.param_trend``, as §7.4 trains), against the
    same model without it; and for an ``Ensemble`` of ``members`` such models, against one."""
    from cnmp_cli.data.format import Channel
    from cnmp_cli.model.normalizer import TREND_KNOTS, Normalizer
    from cnmp_cli.model.spec import ModelSpec
    from cnmp_cli.predict import Ensemble, Observation, Predictor

    sm = [Channel("joints", 6, "motor"), Channel("gripper", 1, "motor"), Channel("fingers", 2, "sensor")]
    gamma = [Channel("h_o", 1, "param"), Channel("h_w", 1, "param")]
    rng = np.random.default_rng(1)
    stats = [np.full(n, v, dtype=np.float32) for n, v in ((9, 0.0), (9, 1.0), (2, 0.0), (2, 1.0))]
    trend = Normalizer(*stats, rng.standard_normal((TREND_KNOTS, 1 + 2, 9)).astype(np.float32))
    models = [_model(seed=k) for k in range(members)]
    predictors = [Predictor(m, ModelSpec(m.config, sm, gamma, None, trend)) for m in models]
    plain = Predictor(models[0], ModelSpec(models[0].config, sm, gamma, None, Normalizer(*stats)))
    starts = [Observation(float(t), {"joints": rng.standard_normal(6)}) for t in rng.random(5)]
    now = Observation(0.5, {"fingers": rng.standard_normal(2)})
    params, query = np.array([3.0, 3.0]), np.array([0.5, 0.51, 1.0])
    one = predictors[0].condition(starts, params)
    without = plain.condition(starts, params)
    together = Ensemble(predictors).condition(starts, params)
    one_times = timed(lambda: one.predict(query, now), repeats, inner)
    return [
        Figure(
            "control tick through the predictor, with a γ trend",
            "s",
            one_times,
            "the same model without it",
            timed(lambda: without.predict(query, now), repeats, inner),
            note="model.param_trend's cost at inference (ratio below 1: slower)",
        ),
        Figure(
            f"control tick through the predictor, an ensemble of {members}",
            "s",
            timed(lambda: together.predict(query, now), repeats, inner),
            "one model through the predictor",
            one_times,
            note="the ensemble's cost at inference (ratio below 1: slower)",
        ),
    ]


def checkpoint_load(repeats: int, inner: int) -> Figure:
    """Loading a checkpoint (``load_checkpoint``: model.json, the weights' SHA-256 and header shapes, the
    weights) against the same load of a copy written before the hash (version 1: no SHA-256 to check)."""
    from cnmp_cli.data.format import Channel
    from cnmp_cli.model.checkpoint import load_checkpoint, save_checkpoint
    from cnmp_cli.model.normalizer import Normalizer
    from cnmp_cli.model.spec import ModelSpec

    model = _model()
    sm = [Channel("joints", 6, "motor"), Channel("gripper", 1, "motor"), Channel("fingers", 2, "sensor")]
    gamma = [Channel("h_o", 1, "param"), Channel("h_w", 1, "param")]
    stats = [np.full(n, v, dtype=np.float32) for n, v in ((9, 0.0), (9, 1.0), (2, 0.0), (2, 1.0))]
    with tempfile.TemporaryDirectory() as tmp:
        hashed, unhashed = Path(tmp) / "model", Path(tmp) / "old" / "model"
        save_checkpoint(hashed, model, ModelSpec(model.config, sm, gamma, None, Normalizer(*stats)), {})
        unhashed.parent.mkdir()
        unhashed.with_suffix(".safetensors").write_bytes(hashed.with_suffix(".safetensors").read_bytes())
        meta = json.loads(hashed.with_suffix(".json").read_text())
        del meta["weights_sha256"]
        unhashed.with_suffix(".json").write_text(json.dumps(meta | {"version": 1}))
        size_kb = hashed.with_suffix(".safetensors").stat().st_size / 1024
        return Figure(
            "checkpoint load with its SHA-256 check",
            "s",
            timed(lambda: load_checkpoint(hashed), repeats, inner),
            "the same load without the check (a checkpoint written before it)",
            timed(lambda: load_checkpoint(unhashed), repeats, inner),
            note=f"the hash's cost on a {size_kb:.0f} KiB weights file (ratio below 1: slower)",
        )


def image_context(repeats: int, inner: int) -> Figure:
    """One 32x32 RGB image into the context (``FrozenCNMP.context``, once per new image: ur10-visual's
    size), with ``model.image_head=keypoints`` against the default ``flatten``."""
    image = np.random.default_rng(2).integers(0, 256, (32, 32, 3), dtype=np.uint8)
    nets = {}
    for head in ("keypoints", "flatten"):
        torch.manual_seed(0)
        nets[head] = FrozenCNMP(CNMP(CNMPConfig(sm_dim=4, image_shape=(32, 32, 3), image_head=head)).eval())
    return Figure(
        "image into the context (32x32 RGB), keypoint head",
        "s",
        timed(lambda: nets["keypoints"].context(None, image), repeats, inner),
        "the flatten head",
        timed(lambda: nets["flatten"].context(None, image), repeats, inner),
        note="model.image_head=keypoints's cost per new image (ratio below 1: slower)",
    )


def plot_inference(curves: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, label in (
        (axes[0], "observations", "observations (200 queries)"),
        (axes[1], "queries", "query points (5 observations)"),
    ):
        sizes = curves[key]["sizes"]
        for name in ("frozen", "eager"):
            ax.loglog(sizes, np.array(curves[key][name]) * 1e6, "o-", label=name)
        ax.set_xlabel(label)
        ax.set_ylabel("µs per trajectory")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("CNMP inference time, fp32, one thread")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
