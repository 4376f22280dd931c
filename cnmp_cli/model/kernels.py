"""The frozen predictor's compiled kernels (numba, cached on disk after the first call).

A network's layers live in one float32 buffer (``blob``) described by a table of rows
``(weight offset, bias offset, n_in, n_out, relu)``, weights stored (n_in, n_out) row-major, so that each
call crosses from Python once with a handful of arguments: at this size the call overhead, not the
arithmetic, is what costs. Matrix products go to BLAS (numba's ``np.dot``, through SciPy).
Shapes: n observations, m query times, H hidden units, D SM dims. The query network's output (m, 2D)
is returned split into mu and sigma before its softplus (both (m, D), contiguous for numpy's SIMD).
"""

from __future__ import annotations

import numba as nb
import numpy as np

LAYER_FIELDS = 5  # weight offset, bias offset, n_in, n_out, relu
ENCODER_INPUT = ("t", "y * mask", "mask", "context")  # the row encode_rows builds: must be the model's
# fast-math without assuming finite values: a NaN from a corrupt checkpoint must reach the output
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}


def pack(layers, blob: list[np.ndarray], size: int):
    """Append ``layers`` (``cnmp.Dense``: weight (in, out), bias (out,), relu) to ``blob``; returns their
    table (L, 5) and the new size."""
    rows = []
    for layer in layers:
        w, b = layer.weight, layer.bias
        rows.append((size, size + w.size, w.shape[0], w.shape[1], int(layer.relu)))
        blob += [np.ascontiguousarray(w, dtype=np.float32).ravel(), np.asarray(b, dtype=np.float32)]
        size += w.size + b.size
    return np.array(rows, dtype=np.int64).reshape(-1, LAYER_FIELDS), size


@nb.njit(cache=True, fastmath=FAST)
def _weights(blob, row):
    """The (n_in, n_out) weight matrix and (n_out,) bias of one table row, as views of ``blob``."""
    w0, b0, n_in, n_out = row[0], row[1], row[2], row[3]
    return blob[w0 : w0 + n_in * n_out].reshape((n_in, n_out)), blob[b0 : b0 + n_out]


@nb.njit(cache=True, fastmath=FAST)
def mlp(blob, layers, x):
    """x (n, n_in) float32, C-contiguous, through the layers of ``layers`` -> (n, n_out)."""
    for row in range(layers.shape[0]):
        w, b = _weights(blob, layers[row])
        relu = layers[row, 4]
        if x.shape[0] == 0:
            x = np.empty((0, w.shape[1]), dtype=np.float32)
            continue
        x = np.dot(x, w)
        for i in range(x.shape[0]):
            out = x[i]
            for j in range(out.shape[0]):
                out[j] += b[j]
                if relu and out[j] < 0.0:  # a NaN stays NaN
                    out[j] = 0.0
    return x


@nb.njit(cache=True, fastmath=FAST)
def split_output(out, sm_dim):
    """The query network's output (m, 2D) -> mu, sigma before its softplus (m, D) each."""
    return np.ascontiguousarray(out[:, :sm_dim]), np.ascontiguousarray(out[:, sm_dim:])


@nb.njit(cache=True, fastmath=FAST)
def encode_rows(blob, layers, t, y, mask, context):
    """Observations t (n,), y and mask (n, D), context (1, C) shared or (n, C) per row -> r_i (n, latent);
    the encoder's input row is ``ENCODER_INPUT``."""
    n, dims = t.shape[0], y.shape[1]
    x = np.empty((n, 1 + 2 * dims + context.shape[1]), dtype=np.float32)
    for i in range(n):
        x[i, 0] = t[i]
        for d in range(dims):
            x[i, 1 + d] = y[i, d] * mask[i, d]
            x[i, 1 + dims + d] = mask[i, d]
        x[i, 1 + 2 * dims :] = context[0] if context.shape[0] == 1 else context[i]
    return mlp(blob, layers, x)


@nb.njit(cache=True, fastmath=FAST)
def mean_bias(blob, w_r, r_sum, extra, count, context_bias):
    """b + W_c c + W_r mean(r) (H,): r_sum (latent,) float64 over ``count`` r_i, plus ``extra`` if count
    is one more than the sum holds (``extra`` empty otherwise). ``w_r`` = (offset, latent, H)."""
    off, latent, hidden = w_r[0], w_r[1], w_r[2]
    if count == 0:
        return context_bias.copy()
    r = np.empty((1, latent), dtype=np.float32)
    for i in range(latent):
        r[0, i] = (r_sum[i] + (extra[i] if extra.shape[0] else 0.0)) / count
    out = np.dot(r, blob[off : off + latent * hidden].reshape((latent, hidden)))[0]
    out += context_bias
    return out


@nb.njit(cache=True, fastmath=FAST)
def gate(r_sum, extra, count, gate_w, gate_b):
    """The gate's softmax (K,) on mean(r): r_sum (latent,) float64 over ``count`` r_i, plus ``extra`` as
    in ``mean_bias``; gate_w (latent, K), gate_b (K,) float64. No r_i: the gate on r = 0."""
    latent, k = gate_w.shape
    logits = gate_b.copy()
    if count:
        for i in range(latent):
            r = (r_sum[i] + (extra[i] if extra.shape[0] else 0.0)) / count
            for j in range(k):
                logits[j] += r * gate_w[i, j]
    top = logits.max()
    total = 0.0
    for j in range(k):
        logits[j] = np.exp(logits[j] - top)
        total += logits[j]
    return logits / total


@nb.njit(cache=True, fastmath=FAST)
def query_points(blob, layers, w_t_off, query_t, bias):
    """Each query time through the whole query network: h1 = ReLU(t w_t + bias), then ``layers``.
    query_t (m,), bias (1, H) shared or (m, H) per query -> mu, pre-sigma (m, D). For a few query times
    (the control tick) and for locally weighted aggregation (a bias per query)."""
    m, hidden = query_t.shape[0], bias.shape[1]
    w_t = blob[w_t_off : w_t_off + hidden]
    h1 = np.empty((m, hidden), dtype=np.float32)
    for q in range(m):
        c = bias[0] if bias.shape[0] == 1 else bias[q]
        for j in range(hidden):
            v = query_t[q] * w_t[j] + c[j]
            h1[q, j] = 0.0 if v < 0.0 else v
    return split_output(mlp(blob, layers, h1), layers[-1, 3] // 2)


@nb.njit(cache=True, fastmath=FAST)
def hinge_table(blob, w_t_off, second, bias, t_lo, t_hi):
    """The second query layer's pre-activation as a piecewise-linear function of t on [t_lo, t_hi] (exact).

    h1_j = ReLU(w_j t + c_j) is a hinge at tau_j = -c_j / w_j, so z2 = W2^T h1 + b2 has slope and intercept
    constant between consecutive breakpoints. Units whose breakpoint lies outside the range are constant
    on it and go into the first interval's terms; each breakpoint inside switches its unit on (w > 0) or
    off (w < 0). ``second`` is the second layer's table row. Returns tau (K,) sorted, slope and intercept
    (K + 1, H2): interval k lies left of tau[k]."""
    w2, b2 = _weights(blob, second)
    hidden, hidden2 = w2.shape
    w_t = blob[w_t_off : w_t_off + hidden]
    tau = np.empty(hidden, dtype=np.float64)
    units = np.empty(hidden, dtype=np.int64)
    start = np.zeros((2, hidden), dtype=np.float32)  # the (w, c) of the units active at t_lo
    k = 0
    corrupt = False
    for i in range(hidden):
        w, c = np.float64(w_t[i]), np.float64(bias[i])
        corrupt |= np.isnan(w) or np.isnan(c)
        if w != 0.0 and t_lo < -c / w < t_hi:
            tau[k] = -c / w
            units[k] = i
            k += 1
        if w * t_lo + c > 0.0:
            start[0, i], start[1, i] = w_t[i], bias[i]
    order = np.argsort(tau[:k])
    first = np.dot(start, w2)
    slopes = np.empty((k + 1, hidden2), dtype=np.float32)
    icpts = np.empty((k + 1, hidden2), dtype=np.float32)
    slopes[0] = first[0]
    icpts[0] = first[1] + b2
    if corrupt:  # every output NaN, as the network would give
        icpts[0] = np.nan
    for s in range(k):
        i = units[order[s]]
        sign = np.float32(1.0) if w_t[i] > 0.0 else np.float32(-1.0)
        sw, sc, row = sign * w_t[i], sign * bias[i], w2[i]
        a0, a1, c0, c1 = slopes[s], slopes[s + 1], icpts[s], icpts[s + 1]
        for j in range(hidden2):
            a1[j] = a0[j] + sw * row[j]
            c1[j] = c0[j] + sc * row[j]
    return tau[:k][order], slopes, icpts


@nb.njit(cache=True, fastmath=FAST)
def hinge_layer(query_t, tau, slopes, icpts):
    """The second query layer's activations from the hinge table: ReLU(t slope_k + icpt_k) with k the
    interval of t. query_t (m,) -> (m, H2)."""
    m, hidden2 = query_t.shape[0], slopes.shape[1]
    h2 = np.empty((m, hidden2), dtype=np.float32)
    for q in range(m):
        t = query_t[q]
        k = np.searchsorted(tau, np.float64(t))
        a, c, out = slopes[k], icpts[k], h2[q]
        for j in range(hidden2):
            v = t * a[j] + c[j]
            out[j] = 0.0 if v < 0.0 else v
    return h2


@nb.njit(cache=True, fastmath=FAST)
def query_hinge(blob, layers, query_t, tau, slopes, icpts):
    """The query network at query_t (m,) from a hinge table of its second layer -> mu, pre-sigma (m, D)."""
    out = mlp(blob, layers[1:], hinge_layer(query_t, tau, slopes, icpts))
    return split_output(out, layers[-1, 3] // 2)


@nb.njit(cache=True, fastmath=FAST)
def trajectory(blob, w_r, w_t_off, layers, r_sum, extra, count, context_bias, query_t):
    """A new conditioning's trajectory in one call: the first-layer bias of the mean r (``mean_bias``), the
    hinge table over [min(0, t), max(1, t)] and mu, pre-sigma (m, D) at query_t (m,). Returns
    (mu, pre-sigma), bias, t_lo, t_hi, tau, slopes, icpts, so that the bias and table can be reused."""
    bias = mean_bias(blob, w_r, r_sum, extra, count, context_bias)
    t_lo, t_hi = min(0.0, np.float64(query_t.min())), max(1.0, np.float64(query_t.max()))
    tau, slopes, icpts = hinge_table(blob, w_t_off, layers[0], bias, t_lo, t_hi)
    return query_hinge(blob, layers, query_t, tau, slopes, icpts), bias, t_lo, t_hi, tau, slopes, icpts
