"""A trained CNMP frozen for inference: the same network as ``cnmp_cli.model.cnmp.CNMP``, its weights
copied into one float32 buffer, evaluated by compiled kernels (``kernels.py``, numba) without autograd or
per-call framework overhead.

What makes it fast (thesis §6: generation is O(n_o + n_q)):
- conditioning keeps a running masked sum of the encoder outputs r_i and their count, so adding or
  removing one observation is one encoder pass, never a re-encoding of the history;
- the query network's first layer is split into its time, r and context columns; the r and context
  contribution is computed once per conditioning and reused for every query time;
- after that, the first hidden layer is ReLU(t w + c): each unit is a hinge in the scalar t, so the
  second layer's pre-activation is piecewise linear in t with at most ``hidden`` breakpoints. For more
  than a few query times it is evaluated exactly from a table of slopes and intercepts built once per
  conditioning (a sort and a running sum), which replaces the (m, hidden) x (hidden, hidden) matmul;
- a new conditioning's whole trajectory (mean, bias, hinge table, every query time) is one compiled
  call, and a control tick (encode the current observation, query a few times) is two;
- the remaining layers, and whole batches (``predict_batch``), are BLAS matmuls.

Shapes: n observations, m query times, D SM dims, C context features; all in normalized units.
"""

from __future__ import annotations

import numpy as np
import torch

from cnmp_cli.model import kernels
from cnmp_cli.model.cnmp import CNMP, observed_shift

HINGE_MIN_QUERIES = 8  # from this many query times on, building the hinge table beats the direct path
NO_EXTRA = np.zeros(0, dtype=np.float32)


def softplus(x: np.ndarray) -> np.ndarray:
    """log(1 + exp(x)) without overflow, in x's dtype (softplus(x) >= x, equal to it beyond 30)."""
    out = np.minimum(x, 30.0, dtype=x.dtype)
    np.exp(out, out=out)
    np.log1p(out, out=out)
    return np.maximum(out, x, out=out)


class FrozenCNMP:
    """Inference-only copy of a CNMP (with the query network of ``expert``); ``condition`` starts a
    ``Conditioning``."""

    def __init__(self, model: CNMP, expert: int | None = None) -> None:
        self.model = model.eval()  # kept for the image encoder (run once per image)
        layout = model.frozen_layout(expert)
        if layout.encoder_input != kernels.ENCODER_INPUT:
            raise ValueError(
                f"the encoder takes {layout.encoder_input}, the kernels build {kernels.ENCODER_INPUT}"
            )
        self.config = model.config
        self.sm_dim = layout.sm_dim
        self.context_dim = layout.context_dim
        self.query_bias = layout.query_bias  # (hidden,)
        self.query_w_t = layout.query_t  # (hidden,)
        self.query_w_r = layout.query_r  # (latent, hidden)
        self.query_w_c = layout.query_context  # (C, hidden)
        self.sigma_min = np.float32(layout.sigma_min)
        # one buffer for the kernels: encoder layers, w_t, W_r, the query layers after the first
        parts: list[np.ndarray] = []
        self.encoder_table, size = kernels.pack(layout.encoder, parts, 0)
        self.w_t_offset = size
        parts.append(self.query_w_t)
        size += self.query_w_t.size
        self.w_r_meta = np.array([size, *self.query_w_r.shape], dtype=np.int64)
        parts.append(self.query_w_r.ravel())
        size += self.query_w_r.size
        self.query_table, size = kernels.pack(layout.query_rest, parts, size)
        self.blob = np.concatenate(parts, dtype=np.float32)

    def context(self, params: np.ndarray | None, image: np.ndarray | None) -> np.ndarray:
        """gamma (P,) normalized and image (H, W[, C]) uint8 -> context (C,)."""
        if not self.context_dim:
            return np.zeros(0, dtype=np.float32)
        if self.model.image_encoder is None:
            return np.asarray(params, dtype=np.float32).reshape(-1)
        with torch.inference_mode():
            dev = self.model.encoder[0].weight.device
            gamma = (
                torch.as_tensor(params, dtype=torch.float32, device=dev)[None] if params is not None else None
            )
            img = (
                torch.as_tensor(np.asarray(image, dtype=np.uint8), device=dev)[None]
                if image is not None
                else None
            )
            return self.model.context(1, gamma, img)[0].cpu().numpy().astype(np.float32)

    def encode(self, t: np.ndarray, y: np.ndarray, mask: np.ndarray, context: np.ndarray) -> np.ndarray:
        """t (n,), y and mask (n, D), context (C,) shared or (n, C) per row -> r_i (n, latent)."""
        t, y, mask = (np.ascontiguousarray(a, dtype=np.float32) for a in (t, y, mask))
        context = np.ascontiguousarray(np.atleast_2d(context), dtype=np.float32)
        return kernels.encode_rows(self.blob, self.encoder_table, t, y, mask, context)

    def gaussian(self, mu: np.ndarray, pre_sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The query network's output split in two halves (..., D) -> mu, sigma (..., D)."""
        sigma = softplus(pre_sigma)
        sigma += self.sigma_min
        return mu, sigma

    def condition(self, context: np.ndarray) -> Conditioning:
        """An empty conditioning for ``context`` (C,); add observations to it."""
        return Conditioning(self, context)

    def predict_batch(
        self, obs_t: np.ndarray, obs_y: np.ndarray, obs_mask: np.ndarray, context: np.ndarray, query_t
    ) -> tuple[np.ndarray, np.ndarray]:
        """B trajectories at once (plain mean aggregation, every slot valid): obs_t (B, n), obs_y and
        obs_mask (B, n, D), context (B, C), query_t (m,) -> mu, sigma (B, m, D). Evaluated in chunks of
        about 2000 query rows, so that the activations stay in cache."""
        chunk = max(1, 2048 // max(1, len(query_t)))
        if len(obs_t) > chunk:
            parts = [
                self.predict_batch(
                    obs_t[i : i + chunk],
                    obs_y[i : i + chunk],
                    obs_mask[i : i + chunk],
                    context[i : i + chunk],
                    query_t,
                )
                for i in range(0, len(obs_t), chunk)
            ]
            return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        B, n = obs_t.shape
        flat = (a.reshape(B * n, *a.shape[2:]) for a in (obs_t, obs_y, obs_mask))
        r = self.encode(*flat, np.repeat(context, n, axis=0)).reshape(B, n, -1).mean(axis=1)  # (B, latent)
        bias = self.query_bias + context @ self.query_w_c + r @ self.query_w_r  # (B, hidden)
        q = np.asarray(query_t, dtype=np.float32)
        halves = kernels.query_points(
            self.blob,
            self.query_table,
            self.w_t_offset,
            np.tile(q, B),
            np.ascontiguousarray(np.repeat(bias, len(q), axis=0), dtype=np.float32),
        )
        mu, pre_sigma = (half.reshape(B, len(q), self.sm_dim) for half in halves)
        if self.config.prior == "shifted":
            as_tensor = torch.from_numpy
            with torch.no_grad():
                mu = (
                    mu
                    + observed_shift(
                        as_tensor(np.ascontiguousarray(obs_t, dtype=np.float32))[..., None],
                        as_tensor(np.ascontiguousarray(obs_y, dtype=np.float32)),
                        as_tensor(np.ascontiguousarray(obs_mask, dtype=np.float32)),
                        torch.ones(B, n),
                        as_tensor(np.tile(q, (B, 1)))[..., None],
                    ).numpy()
                )
        return self.gaussian(mu, pre_sigma)


class Conditioning:
    """The observations a frozen CNMP is conditioned on, as a running masked sum of their r_i.

    ``add``/``remove`` cost one encoder pass / one subtraction; ``predict`` evaluates the query network.
    With ``sigma_lw`` (locally weighted aggregation, §7.6) the r_i are kept individually as well; with
    ``prior='shifted'`` the observations themselves, whose shift is added to every predicted mean.
    """

    def __init__(self, net: FrozenCNMP, context: np.ndarray) -> None:
        self.net = net
        self.context = np.asarray(context, dtype=np.float32)
        latent = net.query_w_r.shape[0]
        self.r_sum = np.zeros(latent, dtype=np.float64)
        self.count = 0
        self.items: dict[int, tuple[float, np.ndarray]] = {}  # handle -> (t, r_i)
        self.shifted = net.config.prior == "shifted"
        self.observed: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}  # handle -> (t, y, mask)
        self._next = 0
        self._context_bias = net.query_bias + self.context @ net.query_w_c  # (hidden,)
        self._bias: np.ndarray | None = None
        self._hinge: tuple | None = None

    def encode(self, t: float, y: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """One observation: t, y and mask (D,) -> r_i (latent,)."""
        return self.net.encode(np.array([t], dtype=np.float32), y[None], mask[None], self.context)[0]

    def add(self, t: float, y: np.ndarray, mask: np.ndarray) -> int:
        """Condition on one more observation; returns a handle for ``remove``."""
        return self.add_encoded(t, self.encode(t, y, mask), y, mask)

    def add_encoded(self, t: float, r: np.ndarray, y: np.ndarray | None = None, mask=None) -> int:
        """Condition on an observation already encoded as ``r`` (latent,) from ``y`` and ``mask`` (D,)
        (needed with ``prior='shifted'`` only); returns a handle."""
        self._check_values(y)
        handle = self._next
        if self.shifted:
            self.observed[handle] = (float(t), np.array(y, np.float32), np.array(mask, np.float32))
        self._next += 1
        self.items[handle] = (float(t), r)
        self.r_sum += r
        self.count += 1
        self._bias = self._hinge = None
        return handle

    def add_many(self, t: np.ndarray, y: np.ndarray, mask: np.ndarray) -> list[int]:
        """Condition on n observations at once (one batched encoder pass): t (n,), y and mask (n, D)."""
        return self.add_many_encoded(
            t, self.net.encode(np.asarray(t, dtype=np.float32), y, mask, self.context), y, mask
        )

    def add_many_encoded(self, t: np.ndarray, r: np.ndarray, y: np.ndarray | None = None, mask=None):
        """Condition on n observations already encoded as ``r`` (n, latent) from ``y`` and ``mask``
        (n, D) (needed with ``prior='shifted'`` only); returns their handles."""
        self._check_values(y)
        handles = list(range(self._next, self._next + len(r)))
        if self.shifted:
            rows = zip(map(float, t), np.array(y, np.float32), np.array(mask, np.float32), strict=True)
            self.observed.update(zip(handles, rows, strict=True))
        self._next += len(r)
        self.items.update(zip(handles, zip(map(float, t), r, strict=True), strict=True))
        self.r_sum += r.sum(0)
        self.count += len(r)
        self._bias = self._hinge = None
        return handles

    def _check_values(self, y: np.ndarray | None) -> None:
        if self.shifted and y is None:
            raise ValueError("a model with prior='shifted' is conditioned on the values, not only on r_i")

    def remove(self, handle: int) -> None:
        self.observed.pop(handle, None)
        _, r = self.items.pop(handle)
        self.r_sum -= r
        self.count -= 1
        self._bias = self._hinge = None
        if not self.items:
            self.r_sum[:] = 0.0

    def first_layer_bias(self, extra: np.ndarray | None = None) -> np.ndarray:
        """b + W_r r + W_c context (hidden,) for the mean r, counting ``extra`` (latent,) as one more r_i."""
        if extra is None and self._bias is not None:
            return self._bias
        net = self.net
        bias = kernels.mean_bias(
            net.blob, net.w_r_meta, self.r_sum, *self._counting(extra), self._context_bias
        )
        if extra is None:
            self._bias = bias
        return bias

    def _counting(self, extra: np.ndarray | None) -> tuple[np.ndarray, int]:
        """``extra`` as the kernels take it (empty for none) and the count of r_i including it."""
        if extra is None:
            return NO_EXTRA, self.count
        return np.asarray(extra, dtype=np.float32), self.count + 1

    def predict(
        self,
        query_t: np.ndarray,
        extra: np.ndarray | None = None,
        sigma_lw: float | None = None,
        extra_values: tuple | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """query_t (m,) -> mu, sigma (m, D); ``extra`` (latent,) an observation counted only in this call,
        encoded from ``extra_values`` (t, y (D,), mask (D,)), which ``prior='shifted'`` needs too."""
        return self.net.gaussian(*self.outputs(query_t, extra, sigma_lw, extra_values))

    def outputs(
        self,
        query_t: np.ndarray,
        extra: np.ndarray | None = None,
        sigma_lw: float | None = None,
        extra_values: tuple | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The query network's two halves (m, D) at query_t (m,): mu (with the prior's shift) and sigma
        before its softplus."""
        mu, pre_sigma = self._network_outputs(query_t, extra, sigma_lw)
        if not self.shifted:
            return mu, pre_sigma
        if extra is not None and extra_values is None:
            raise ValueError("a model with prior='shifted' needs the extra observation's values")
        return mu + self._shift(query_t, [] if extra is None else [extra_values]), pre_sigma

    def _shift(self, query_t: np.ndarray, extra: list[tuple]) -> np.ndarray:
        """``observed_shift`` (m, D) of the observations (and ``extra``) at query_t (m,)."""
        rows = [*self.observed.values(), *extra]
        if not rows:
            return np.float32(0.0)
        t = torch.tensor([[[r[0]] for r in rows]], dtype=torch.float32)
        y, mask = (torch.from_numpy(np.stack([r[k] for r in rows]))[None] for k in (1, 2))
        query = torch.from_numpy(np.asarray(query_t, dtype=np.float32)).reshape(1, -1, 1)
        with torch.no_grad():
            return observed_shift(t, y, mask, torch.ones(1, len(rows)), query)[0].numpy()

    def _network_outputs(
        self, query_t: np.ndarray, extra: np.ndarray | None, sigma_lw: float | None
    ) -> tuple[np.ndarray, np.ndarray]:
        net = self.net
        query_t = np.ascontiguousarray(query_t, dtype=np.float32)
        table = self._hinge if extra is None else None
        if (
            table is not None
            and len(query_t)
            and not (table[0] <= min(0.0, query_t.min()) and max(1.0, query_t.max()) <= table[1])
        ):
            table = None
        if sigma_lw is not None:
            bias = self._local_bias(query_t, extra, sigma_lw)
            out = kernels.query_points(net.blob, net.query_table, net.w_t_offset, query_t, bias)
        elif table is not None:
            out = kernels.query_hinge(net.blob, net.query_table, query_t, *table[2:])
        elif len(net.query_table) < 2 or len(query_t) < HINGE_MIN_QUERIES:
            bias = self.first_layer_bias(extra)[None]
            out = kernels.query_points(net.blob, net.query_table, net.w_t_offset, query_t, bias)
        else:
            out, bias, *table = kernels.trajectory(
                net.blob,
                net.w_r_meta,
                net.w_t_offset,
                net.query_table,
                self.r_sum,
                *self._counting(extra),
                self._context_bias,
                query_t,
            )
            if extra is None:
                self._bias, self._hinge = bias, table
        return out

    def _local_bias(self, query_t: np.ndarray, extra: np.ndarray | None, sigma_lw: float) -> np.ndarray:
        """First-layer bias (m, hidden) with a normalized Gaussian weighting of the r_i per query time."""
        items = list(self.items.values())
        if extra is not None:
            raise ValueError("locally weighted prediction takes its observations through add()")
        if not items:
            return self.first_layer_bias()[None]
        t_i = np.array([t for t, _ in items], dtype=np.float32)
        r_i = np.stack([r for _, r in items])
        log_w = -0.5 * ((query_t[:, None] - t_i[None, :]) / sigma_lw) ** 2
        w = np.exp(log_w - log_w.max(axis=1, keepdims=True))
        w /= w.sum(axis=1, keepdims=True)
        return np.ascontiguousarray(self._context_bias + (w @ r_i).astype(np.float32) @ self.net.query_w_r)


class FrozenExperts:
    """A CNMP of K experts frozen: a ``FrozenCNMP`` per expert (their encoders hold the same weights, so an
    observation is encoded once for all) and the gate, latent -> K."""

    def __init__(self, model: CNMP) -> None:
        self.heads = [FrozenCNMP(model, k) for k in range(model.config.experts)]
        self.gate_w = model.gate.weight.detach().cpu().numpy().T.astype(np.float64)  # (latent, K)
        self.gate_b = model.gate.bias.detach().cpu().numpy().astype(np.float64)  # (K,)
        self.context = self.heads[0].context
        self.encode = self.heads[0].encode

    def condition(self, context: np.ndarray) -> ExpertConditioning:
        return ExpertConditioning(self, context)


class ExpertConditioning:
    """One conditioning per expert, kept alike: an observation is encoded once and added to each."""

    def __init__(self, net: FrozenExperts, context: np.ndarray) -> None:
        self.net = net
        self.parts = [head.condition(context) for head in net.heads]

    def encode(self, t: float, y: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return self.parts[0].encode(t, y, mask)

    def add(self, t: float, y: np.ndarray, mask: np.ndarray) -> int:
        r = self.encode(t, y, mask)
        return [part.add_encoded(t, r, y, mask) for part in self.parts][0]

    def add_many(self, t: np.ndarray, y: np.ndarray, mask: np.ndarray) -> list[int]:
        first = self.parts[0]
        r = self.net.encode(np.asarray(t, dtype=np.float32), y, mask, first.context)
        return [part.add_many_encoded(t, r, y, mask) for part in self.parts][0]

    def remove(self, handle: int) -> None:
        for part in self.parts:
            part.remove(handle)

    def probabilities(self, extra: np.ndarray | None = None) -> np.ndarray:
        """Each expert's probability (K,) given the observations (and ``extra``, counted once more)."""
        first = self.parts[0]
        net = self.net
        return kernels.gate(first.r_sum, *first._counting(extra), net.gate_w, net.gate_b)

    def predict(
        self,
        query_t: np.ndarray,
        extra: np.ndarray | None = None,
        sigma_lw: float | None = None,
        extra_values: tuple | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """query_t (m,) -> every expert's mu, sigma (K, m, D) and their probabilities (K,): each expert's
        query network in turn, one softplus for all."""
        first = self.parts[0].outputs(query_t, extra, sigma_lw, extra_values)
        mu = np.empty((len(self.parts), *first[0].shape), dtype=first[0].dtype)
        pre_sigma = np.empty_like(mu)
        mu[0], pre_sigma[0] = first
        for k, part in enumerate(self.parts[1:], 1):
            mu[k], pre_sigma[k] = part.outputs(query_t, extra, sigma_lw, extra_values)
        return (*self.net.heads[0].gaussian(mu, pre_sigma), self.probabilities(extra))
