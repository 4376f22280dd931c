"""A trained CNMP frozen for inference: the same network as ``cnmp_cli.model.cnmp.CNMP``, its weights
copied into float32 numpy arrays, evaluated without autograd or per-call framework overhead.

What makes it fast (thesis §6: generation is O(n_o + n_q)):
- conditioning keeps a running masked sum of the encoder outputs r_i and their count, so adding or
  removing one observation is one encoder pass, never a re-encoding of the history;
- the query network's first layer is split into its time, r and context columns; the r and context
  contribution is computed once per conditioning and reused for every query time, so a trajectory is
  one outer product plus a chain of batched matmuls;
- after that, the first hidden layer is ReLU(t w + c): each unit is a hinge in the scalar t, so the
  second layer's pre-activation is piecewise linear in t with at most ``hidden`` breakpoints. For many
  query times it is evaluated exactly from a table of slopes and intercepts built once per conditioning
  (a sort and a cumulative sum), which replaces the (m, hidden) x (hidden, hidden) matmul by a gather;
- buffers for the hidden activations are kept per query count and reused.

Shapes: n observations, m query times, D SM dims, C context features; all in normalized units.
"""

from __future__ import annotations

import numpy as np
import torch

from cnmp_cli.model.cnmp import CNMP

HINGE_MIN_QUERIES = 512  # from this many query times on, building the hinge table beats the matmul


def _layers(seq: torch.nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W^T (in, out), b (out,)) float32 of each Linear in ``seq``."""
    return [
        (m.weight.detach().cpu().numpy().T.astype(np.float32).copy(), m.bias.detach().cpu().numpy().copy())
        for m in seq
        if isinstance(m, torch.nn.Linear)
    ]


def softplus(x: np.ndarray) -> np.ndarray:
    """log(1 + exp(x)) without overflow, in x's dtype (softplus(x) >= x, equal to it beyond 30)."""
    return np.maximum(np.log1p(np.exp(np.minimum(x, 30.0, dtype=x.dtype))), x)


class FrozenCNMP:
    """Inference-only copy of a CNMP; ``condition`` starts a ``Conditioning``."""

    def __init__(self, model: CNMP) -> None:
        self.model = model.eval()  # kept for the image encoder (run once per image)
        self.config = model.config
        self.sm_dim = model.config.sm_dim
        self.context_dim = model.context_dim
        self.encoder = _layers(model.encoder)
        query = _layers(model.query)
        first_w, self.query_bias = query[0]  # (1 + latent + C, hidden), (hidden,)
        latent = model.config.latent
        self.query_w_t = first_w[0].copy()  # (hidden,)
        self.query_w_r = first_w[1 : 1 + latent].copy()  # (latent, hidden)
        self.query_w_c = first_w[1 + latent :].copy()  # (C, hidden)
        self.query_rest = query[1:]
        self.sigma_min = np.float32(model.config.sigma_min)
        if len(self.query_rest) >= 2:  # the hinge table of the second layer (see the module docstring)
            w2 = self.query_rest[0][0].astype(np.float64)  # (hidden, hidden2)
            self.hinge_slope_rows = self.query_w_t.astype(np.float64)[:, None] * w2  # w_j W2[j]
            self.hinge_w2 = w2

    def context(self, params: np.ndarray | None, image: np.ndarray | None) -> np.ndarray:
        """gamma (P,) normalized and image (H, W[, C]) uint8 -> context (C,)."""
        if not self.context_dim:
            return np.zeros(0, dtype=np.float32)
        if self.model.image_encoder is None:
            return np.asarray(params, dtype=np.float32).reshape(-1)
        with torch.inference_mode():
            dev = self.model.query[0].weight.device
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
        """t (n,), y and mask (n, D) (y already zero where unobserved), context (C,) -> r_i (n, latent)."""
        n = len(t)
        x = np.empty((n, 1 + 2 * self.sm_dim + self.context_dim), dtype=np.float32)
        x[:, 0] = t
        x[:, 1 : 1 + self.sm_dim] = y * mask
        x[:, 1 + self.sm_dim : 1 + 2 * self.sm_dim] = mask
        x[:, 1 + 2 * self.sm_dim :] = context
        for k, (w, b) in enumerate(self.encoder):
            x = x @ w
            x += b
            if k < len(self.encoder) - 1:
                np.maximum(x, 0.0, out=x)
        return x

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
        ctx = np.repeat(context, n, axis=0)
        r = self.encode(obs_t.reshape(-1), obs_y.reshape(B * n, -1), obs_mask.reshape(B * n, -1), ctx)
        r = r.reshape(B, n, -1).mean(axis=1)  # (B, latent)
        bias = self.query_bias + context @ self.query_w_c + r @ self.query_w_r  # (B, hidden)
        q = np.asarray(query_t, dtype=np.float32)
        h = q[None, :, None] * self.query_w_t[None, None, :] + bias[:, None, :]  # (B, m, hidden)
        h = np.maximum(h, 0.0, out=h).reshape(B * len(q), -1)
        for k, (w, b) in enumerate(self.query_rest):
            h = h @ w
            h += b
            if k < len(self.query_rest) - 1:
                np.maximum(h, 0.0, out=h)
        h = h.reshape(B, len(q), -1)
        return h[..., : self.sm_dim], self.sigma_min + softplus(h[..., self.sm_dim :])

    def hinge_table(self, bias: np.ndarray):
        """For first-layer bias c (hidden,): sorted breakpoints (K,) and the second layer's slope and
        intercept (K + 1, hidden2) on each interval between them (float32)."""
        w = self.query_w_t.astype(np.float64)
        c = bias.astype(np.float64)
        moving = w != 0
        active_first = np.where(moving, w < 0, c > 0)  # active as t -> -inf
        slope0 = self.hinge_slope_rows[active_first].sum(0)
        icpt0 = (c[active_first, None] * self.hinge_w2[active_first]).sum(0) + self.query_rest[0][1]
        idx = np.flatnonzero(moving)
        tau = -c[idx] / w[idx]
        order = idx[np.argsort(tau)]
        sign = np.where(w[order] > 0, 1.0, -1.0)[:, None]
        slope = np.vstack([slope0, slope0 + np.cumsum(sign * self.hinge_slope_rows[order], axis=0)])
        icpt = np.vstack([icpt0, icpt0 + np.cumsum(sign * c[order, None] * self.hinge_w2[order], axis=0)])
        return np.sort(tau), slope.astype(np.float32), icpt.astype(np.float32)


class Conditioning:
    """The observations a frozen CNMP is conditioned on, as a running masked sum of their r_i.

    ``add``/``remove`` cost one encoder pass / one subtraction; ``predict`` evaluates the query network.
    With ``sigma_lw`` (locally weighted aggregation, §7.6) the r_i are kept individually as well.
    """

    def __init__(self, net: FrozenCNMP, context: np.ndarray) -> None:
        self.net = net
        self.context = np.asarray(context, dtype=np.float32)
        latent = net.query_w_r.shape[0]
        self.r_sum = np.zeros(latent, dtype=np.float64)
        self.count = 0
        self.items: dict[int, tuple[float, np.ndarray]] = {}  # handle -> (t, r_i)
        self._next = 0
        self._context_bias = net.query_bias + self.context @ net.query_w_c  # (hidden,)
        self._bias: np.ndarray | None = None
        self._hinge: tuple | None = None
        self._buffers: dict[int, list[np.ndarray]] = {}

    def encode(self, t: float, y: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """One observation: t, y and mask (D,) -> r_i (latent,)."""
        return self.net.encode(np.array([t], dtype=np.float32), y[None], mask[None], self.context)[0]

    def add(self, t: float, y: np.ndarray, mask: np.ndarray) -> int:
        """Condition on one more observation; returns a handle for ``remove``."""
        r = self.encode(t, y, mask)
        handle = self._next
        self._next += 1
        self.items[handle] = (float(t), r)
        self.r_sum += r
        self.count += 1
        self._bias = self._hinge = None
        return handle

    def add_many(self, t: np.ndarray, y: np.ndarray, mask: np.ndarray) -> list[int]:
        """Condition on n observations at once (one batched encoder pass): t (n,), y and mask (n, D)."""
        r = self.net.encode(np.asarray(t, dtype=np.float32), y, mask, self.context)
        handles = list(range(self._next, self._next + len(r)))
        self._next += len(r)
        self.items.update(zip(handles, zip(map(float, t), r, strict=True), strict=True))
        self.r_sum += r.sum(0)
        self.count += len(r)
        self._bias = self._hinge = None
        return handles

    def remove(self, handle: int) -> None:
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
        total, count = self.r_sum, self.count
        if extra is not None:
            total, count = total + extra, count + 1
        r = (total / count).astype(np.float32) if count else np.zeros_like(self.net.query_w_r[:, 0])
        bias = self._context_bias + r @ self.net.query_w_r
        if extra is None:
            self._bias = bias
        return bias

    def predict(
        self, query_t: np.ndarray, extra: np.ndarray | None = None, sigma_lw: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """query_t (m,) -> mu, sigma (m, D); ``extra`` (latent,) an observation counted only in this call."""
        net = self.net
        query_t = np.asarray(query_t, dtype=np.float32)
        m = len(query_t)
        buffers = self._buffers.get(m)
        if buffers is None:
            buffers = [np.empty((m, w.shape[1]), dtype=np.float32) for w, _ in net.query_rest]
            buffers.insert(0, np.empty((m, net.query_w_t.shape[0]), dtype=np.float32))
            self._buffers[m] = buffers
        h = buffers[0]
        layers = list(enumerate(net.query_rest))
        cached = extra is None and self._hinge is not None
        if sigma_lw is None and len(net.query_rest) >= 2 and (cached or m >= HINGE_MIN_QUERIES):
            if extra is not None or self._hinge is None:
                table = net.hinge_table(self.first_layer_bias(extra))
                if extra is None:
                    self._hinge = table
            else:
                table = self._hinge
            tau, slope, icpt = table
            k = np.searchsorted(tau, query_t)
            h = buffers[1]
            np.multiply(query_t[:, None], slope[k], out=h)
            h += icpt[k]
            layers = layers[1:]
        elif sigma_lw is None:  # [t, 1] (m, 2) @ [w_t; bias] (2, hidden): one BLAS call
            t1 = np.empty((m, 2), dtype=np.float32)
            t1[:, 0], t1[:, 1] = query_t, 1.0
            np.matmul(t1, np.vstack([net.query_w_t, self.first_layer_bias(extra)]), out=h)
        else:
            h[:] = self._local_bias(query_t, extra, sigma_lw)
            h += query_t[:, None] * net.query_w_t[None, :]
        np.maximum(h, 0.0, out=h)
        for k, (w, b) in layers:
            out = buffers[k + 1]
            np.matmul(h, w, out=out)
            out += b
            if k < len(net.query_rest) - 1:
                np.maximum(out, 0.0, out=out)
            h = out
        return h[:, : net.sm_dim].copy(), net.sigma_min + softplus(h[:, net.sm_dim :])

    def _local_bias(self, query_t: np.ndarray, extra: np.ndarray | None, sigma_lw: float) -> np.ndarray:
        """First-layer bias (m, hidden) with a normalized Gaussian weighting of the r_i per query time."""
        items = list(self.items.values())
        if extra is not None:
            raise ValueError("locally weighted prediction takes its observations through add()")
        if not items:
            return np.broadcast_to(self.first_layer_bias(), (len(query_t), len(self._context_bias)))
        t_i = np.array([t for t, _ in items], dtype=np.float32)
        r_i = np.stack([r for _, r in items])
        log_w = -0.5 * ((query_t[:, None] - t_i[None, :]) / sigma_lw) ** 2
        w = np.exp(log_w - log_w.max(axis=1, keepdims=True))
        w /= w.sum(axis=1, keepdims=True)
        return self._context_bias + (w @ r_i).astype(np.float32) @ self.net.query_w_r
