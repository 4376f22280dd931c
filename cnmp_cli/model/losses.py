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
    probs: torch.Tensor,
    target: torch.Tensor,
    beta: float = 0.0,
    batch_entropy: float = 0.0,
    sample_entropy: float = 0.0,
    kind: str = "mixture",
) -> torch.Tensor:
    """The loss of K experts: mu, sigma (B, K, m, D), their probabilities (B, K), target (B, m, D).

    ``kind="mixture"``: the experts learn the negative log-likelihood of each sample's targets under their
    equally weighted mixture, -log sum_k prod N(target | mu_k, sigma_k) / K, per target dim (an expert
    explains a sample's whole trajectory and learns from it in proportion to its responsibility, as in EM),
    and the gate learns to predict those responsibilities (their cross-entropy); the gate never steers
    which expert learns what, so that no expert wins by being chosen early.
    ``kind="cnep"``: CNEP's gate-weighted NLL, the mean over samples of sum_k p_k NLL_k. Either with
    ``beta`` (each term weighted as in ``gaussian_nll``), less ``batch_entropy`` times the entropy of the
    batch's mean gate (so that every expert is used), plus ``sample_entropy`` times the mean entropy of
    each sample's gate (so that the gate decides); the entropies in units of log K (1: uniform).
    """
    target = target.unsqueeze(1)
    nll = torch.log(sigma) + 0.5 * ((target - mu) / sigma) ** 2 + 0.5 * math.log(2 * math.pi)
    if beta:
        nll = nll * sigma.detach() ** (2 * beta)
    if kind == "mixture":
        log_p, sample_nll = torch.log(probs.clamp_min(1e-12)), nll.sum(dim=(2, 3))  # (B, K)
        size = nll.shape[2] * nll.shape[3]
        experts = -torch.logsumexp(-sample_nll, dim=-1).mean() / size
        responsibility = torch.softmax(-sample_nll, dim=-1).detach()
        loss = experts - (responsibility * log_p).sum(-1).mean()  # the gate learns the responsibilities
    else:
        loss = (probs * nll.mean(dim=(2, 3))).sum(-1).mean()
    k = probs.shape[-1]
    if k > 1:

        def entropy(p: torch.Tensor) -> torch.Tensor:
            return -(p * torch.log(p.clamp_min(1e-12))).sum(-1) / math.log(k)

        loss = loss - batch_entropy * entropy(probs.mean(0)) + sample_entropy * entropy(probs).mean()
    return loss
