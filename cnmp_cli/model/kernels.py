"""The frozen predictor's inner loops, compiled with numba (cached on disk after the first call).

A network's layers live in one float32 buffer (``blob``) described by a table of rows
``(weight offset, bias offset, n_in, n_out, relu)``, weights stored (n_in, n_out) row-major, so that each
call crosses from Python once with a handful of arguments: the control tick is dominated by call
overhead, not arithmetic. Shapes: m query times, H hidden units, D SM dims.
"""

from __future__ import annotations

import numba as nb
import numpy as np

LAYER_FIELDS = 5  # weight offset, bias offset, n_in, n_out, relu
# fast-math without assuming finite values: a NaN from a corrupt checkpoint must reach the output
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}


def pack(layers: list[tuple[np.ndarray, np.ndarray]], relu_last: bool, blob: list[np.ndarray], size: int):
    """Append ``layers`` ((W (in, out), b (out,)) each) to ``blob``; returns their table (L, 5) and the new
    size. ReLU after every layer but the last (and after the last too with ``relu_last``)."""
    rows = []
    for k, (w, b) in enumerate(layers):
        relu = 1 if (k < len(layers) - 1 or relu_last) else 0
        rows.append((size, size + w.size, w.shape[0], w.shape[1], relu))
        blob += [np.ascontiguousarray(w, dtype=np.float32).ravel(), np.asarray(b, dtype=np.float32)]
        size += w.size + b.size
    return np.array(rows, dtype=np.int64).reshape(-1, LAYER_FIELDS), size


@nb.njit(cache=True, fastmath=FAST)
def _chain(blob, layers, x):
    """x (n_in,) through the layers of ``layers`` -> (n_out,) float32."""
    h = x
    for row in range(layers.shape[0]):
        w0, b0, n_in, n_out, relu = layers[row]
        out = blob[b0 : b0 + n_out].copy()
        for i in range(n_in):
            xi = h[i]
            if xi != 0.0:
                w = blob[w0 + i * n_out : w0 + (i + 1) * n_out]
                for j in range(n_out):
                    out[j] += xi * w[j]
        if relu:
            for j in range(n_out):
                if out[j] < 0.0:
                    out[j] = 0.0
        h = out
    return h


@nb.njit(cache=True, fastmath=FAST)
def encode_rows(blob, layers, t, y, mask, context):
    """Observations t (n,), y and mask (n, D), context (C,) -> r (n, latent), one row at a time; the
    encoder's input row is [t, y * mask, mask, context]."""
    n, dims, latent = t.shape[0], y.shape[1], layers[-1, 3]
    x = np.empty(1 + 2 * dims + context.shape[0], dtype=np.float32)
    x[1 + 2 * dims :] = context
    r = np.empty((n, latent), dtype=np.float32)
    for i in range(n):
        x[0] = t[i]
        for d in range(dims):
            x[1 + d] = y[i, d] * mask[i, d]
            x[1 + dims + d] = mask[i, d]
        r[i] = _chain(blob, layers, x)
    return r


@nb.njit(cache=True, fastmath=FAST)
def _softplus(x):
    if x > 30.0:
        return x
    return np.log1p(np.exp(x))


@nb.njit(cache=True, fastmath=FAST)
def mean_bias(blob, w_r, r_sum, extra, count, context_bias):
    """b + W_c c + W_r mean(r) (H,): r_sum (latent,) float64 over ``count`` r_i, plus ``extra`` if count
    is one more than the sum holds (``extra`` empty otherwise). ``w_r`` = (offset, latent, H)."""
    off, latent, hidden = w_r[0], w_r[1], w_r[2]
    out = context_bias.copy()
    if count == 0:
        return out
    has_extra = extra.shape[0] > 0
    for i in range(latent):
        ri = r_sum[i] + (extra[i] if has_extra else 0.0)
        ri = np.float32(ri / count)
        if ri != 0.0:
            w = blob[off + i * hidden : off + (i + 1) * hidden]
            for j in range(hidden):
                out[j] += ri * w[j]
    return out


@nb.njit(cache=True, fastmath=FAST)
def _output(h, sigma_min, sm_dim, mu, sigma, q):
    for d in range(sm_dim):
        mu[q, d] = h[d]
        sigma[q, d] = sigma_min + _softplus(h[sm_dim + d])


@nb.njit(cache=True, fastmath=FAST)
def query_points(blob, layers, w_t_off, query_t, bias, sigma_min, sm_dim):
    """Each query time through the whole query network: h1 = ReLU(t w_t + bias), then ``layers``.
    query_t (m,), bias (1, H) shared or (m, H) per query -> mu, sigma (m, D). For a few query times (the
    control tick) and for locally weighted aggregation (a bias per query)."""
    m, hidden = query_t.shape[0], bias.shape[1]
    shared = bias.shape[0] == 1
    mu = np.empty((m, sm_dim), dtype=np.float32)
    sigma = np.empty((m, sm_dim), dtype=np.float32)
    h1 = np.empty(hidden, dtype=np.float32)
    w_t = blob[w_t_off : w_t_off + hidden]
    for q in range(m):
        t = query_t[q]
        c = bias[0] if shared else bias[q]
        for j in range(hidden):
            v = t * w_t[j] + c[j]
            h1[j] = 0.0 if v < 0.0 else v
        _output(_chain(blob, layers, h1), sigma_min, sm_dim, mu, sigma, q)
    return mu, sigma


@nb.njit(cache=True, fastmath=FAST)
def hinge_table(blob, w_t_off, second, bias, t_lo, t_hi):
    """The second query layer's pre-activation as a piecewise-linear function of t on [t_lo, t_hi] (exact).

    h1_j = ReLU(w_j t + c_j) is a hinge at tau_j = -c_j / w_j, so z2 = W2^T h1 + b2 has slope and intercept
    constant between consecutive breakpoints. Units whose breakpoint lies outside the range are constant
    on it and go into the first interval's terms; each breakpoint inside switches its unit on (w > 0) or
    off (w < 0). ``second`` is the second layer's table row. Returns tau (K,) sorted, slope and intercept
    (K + 1, H2): interval k lies left of tau[k]."""
    w2_off, b2_off, hidden, hidden2 = second[0], second[1], second[2], second[3]
    slope = np.zeros(hidden2, dtype=np.float64)
    icpt = np.zeros(hidden2, dtype=np.float64)
    for j in range(hidden2):
        icpt[j] = blob[b2_off + j]
    tau = np.empty(hidden, dtype=np.float64)
    units = np.empty(hidden, dtype=np.int64)
    k = 0
    for i in range(hidden):
        w = np.float64(blob[w_t_off + i])
        c = np.float64(bias[i])
        if np.isnan(w) or np.isnan(c):  # a corrupt model: every output NaN, as the network would give
            icpt[:] = np.nan
        if w != 0.0 and t_lo < -c / w < t_hi:
            tau[k] = -c / w
            units[k] = i
            k += 1
        if w * t_lo + c > 0.0:  # active at the start of the range
            row = blob[w2_off + i * hidden2 : w2_off + (i + 1) * hidden2]
            for j in range(hidden2):
                slope[j] += w * row[j]
                icpt[j] += c * row[j]
    order = np.argsort(tau[:k])
    slopes = np.empty((k + 1, hidden2), dtype=np.float32)
    icpts = np.empty((k + 1, hidden2), dtype=np.float32)
    slopes[0] = slope
    icpts[0] = icpt
    for s in range(k):
        i = units[order[s]]
        w = np.float64(blob[w_t_off + i])
        c = np.float64(bias[i])
        sign = 1.0 if w > 0.0 else -1.0
        row = blob[w2_off + i * hidden2 : w2_off + (i + 1) * hidden2]
        sw, sc = sign * w, sign * c
        for j in range(hidden2):
            slope[j] += sw * row[j]
            icpt[j] += sc * row[j]
        slopes[s + 1] = slope
        icpts[s + 1] = icpt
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
