"""The training losses: the Gaussian NLL of one CNMP (thesis Eq. 5.1, with β-NLL) and that of K experts."""

from __future__ import annotations

import math

import torch


def gaussian_nll(
    mu: torch.Tensor, sigma: torch.Tensor, target: torch.Tensor, beta: float = 0.0
) -> torch.Tensor:
    """Mean negative log-likelihood of target under N(mu, sigma^2), all (B, m, D) (thesis Eq. 5.1).

    ``beta`` > 0 weights each term by sigma^(2 beta) (without its gradient), the beta-NLL of Seitzer et al.
    (2022): plain NLL (beta = 0) learns slowly where it predicts a large sigma, so hard segments of a
    trajectory stay underfit; beta = 0.5 balances that, beta = 1 gives mean-squared-error gradients for mu.
    """
    nll = torch.log(sigma) + 0.5 * ((target - mu) / sigma) ** 2 + 0.5 * math.log(2 * math.pi)
    if beta:
        nll = nll * sigma.detach() ** (2 * beta)
    return nll.mean()


def expert_loss(
    mu: torch.Tensor,
    sigma: torch.Tensor,
    log_probs: torch.Tensor,
    target: torch.Tensor,
    beta: float = 0.0,
    batch_entropy: float = 0.0,
    sample_entropy: float = 0.0,
    kind: str = "mixture",
) -> torch.Tensor:
    """The loss of K experts: mu, sigma (B, K, m, D), the gate's log-probabilities (B, K), target (B, m, D).

    ``kind="mixture"``: each expert learns each sample's NLL weighted by its responsibility for the
    sample's whole set of targets under the experts' equally weighted mixture, softmax_k(-sum NLL_k) (the
    gradient of the mixture's NLL, as in EM; per target dim), and the gate learns to predict those
    responsibilities (their cross-entropy); the gate never steers which expert learns what, so that no
    expert wins by being chosen early. ``beta`` weights the NLL terms the experts learn (``gaussian_nll``),
    not the likelihoods that decide the responsibilities.
    ``kind="cnep"``: CNEP's gate-weighted NLL, the mean over samples of sum_k p_k NLL_k (with ``beta``).
    Either less ``batch_entropy`` times the entropy of the batch's mean gate (so that every expert is used;
    under DDP, each process's share of the batch), plus ``sample_entropy`` times the mean entropy of each
    sample's gate (so that the gate decides); the entropies in units of log K (1: uniform).
    """
    target = target.unsqueeze(1)
    nll = torch.log(sigma) + 0.5 * ((target - mu) / sigma) ** 2 + 0.5 * math.log(2 * math.pi)
    weighted = nll * sigma.detach() ** (2 * beta) if beta else nll
    probs = log_probs.exp()
    if kind == "mixture":
        responsibility = torch.softmax(-nll.detach().sum(dim=(2, 3)), dim=-1)  # (B, K)
        experts = (responsibility * weighted.mean(dim=(2, 3))).sum(-1).mean()
        loss = experts - (responsibility * log_probs).sum(-1).mean()  # the gate learns the responsibilities
    elif kind == "cnep":
        loss = (probs * weighted.mean(dim=(2, 3))).sum(-1).mean()
    else:
        raise ValueError(f"expert loss {kind!r}: expected mixture or cnep")
    k = probs.shape[-1]
    if k > 1:

        def entropy(p: torch.Tensor, log_p: torch.Tensor) -> torch.Tensor:
            return -(p * log_p).sum(-1) / math.log(k)

        # the log of the batch's mean gate, finite where an expert's share underflows
        log_mean = torch.logsumexp(log_probs, dim=0) - math.log(len(log_probs))
        loss = loss - batch_entropy * entropy(log_mean.exp(), log_mean)
        loss = loss + sample_entropy * entropy(probs, log_probs).mean()
    return loss
