"""``Predictor``: a trained CNMP conditioned on observations predicts the whole trajectory as a Gaussian
(``Prediction``); ``Conditioned`` adds and removes observations tick by tick; ``Ensemble`` averages runs."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import h5py
import numpy as np

from cnmp_cli import run as run_folder
from cnmp_cli.data.format import Channel
from cnmp_cli.errors import CnmpError
from cnmp_cli.model.checkpoint import load_checkpoint
from cnmp_cli.model.cnmp import CNMP
from cnmp_cli.model.frozen import Conditioning, ExpertConditioning, FrozenCNMP, FrozenExperts
from cnmp_cli.model.spec import ModelSpec
from cnmp_cli.outputs import PREDICTION, claim
from cnmp_cli.predict.conditions import Observation


@dataclass
class Prediction:
    """The predicted Gaussian at phases ``t`` (m,): ``mean`` and ``std`` (m, D), in the user's units.

    A model of K experts also gives each expert's ``expert_means`` and ``expert_stds`` (K, m, D) and
    ``expert_probs`` (K,); ``mean`` and ``std`` are those of the chosen one, ``expert`` (the most probable
    unless another was asked for)."""

    t: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    channels: list[Channel]
    expert_means: np.ndarray | None = None
    expert_stds: np.ndarray | None = None
    expert_probs: np.ndarray | None = None
    expert: int = 0

    def of_expert(self, k: int) -> Prediction:
        """The same prediction following expert ``k``."""
        return replace(self, mean=self.expert_means[k], std=self.expert_stds[k], expert=int(k))

    def channel(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std (m, dim) of one channel."""
        start = 0
        for c in self.channels:
            if c.name == name:
                return self.mean[:, start : start + c.dim], self.std[:, start : start + c.dim]
            start += c.dim
        raise CnmpError(
            f"unknown channel {name!r}, expected one of {', '.join(c.name for c in self.channels)}"
        )

    def columns(self) -> list[str]:
        """The CSV's columns: t, every SM dim's mean and std; with experts, each expert's too (``_e<k>``)
        and its probability ``p_e<k>``."""
        names = [c.name if c.dim == 1 else f"{c.name}_{i}" for c in self.channels for i in range(c.dim)]
        columns = ["t"] + [f"{n}_mean" for n in names] + [f"{n}_std" for n in names]
        for k in range(0 if self.expert_probs is None else len(self.expert_probs)):
            columns += [f"{n}_mean_e{k}" for n in names] + [f"{n}_std_e{k}" for n in names] + [f"p_e{k}"]
        return columns

    def rows(self) -> np.ndarray:
        """The CSV's rows (m, columns)."""
        parts = [self.t, self.mean, self.std]
        for k in range(0 if self.expert_probs is None else len(self.expert_probs)):
            parts += [self.expert_means[k], self.expert_stds[k], np.full(len(self.t), self.expert_probs[k])]
        return np.column_stack(parts)

    def _expert_arrays(self) -> dict:
        if self.expert_probs is None:
            return {}
        return {
            "expert_means": self.expert_means,
            "expert_stds": self.expert_stds,
            "expert_probs": self.expert_probs,
            "expert": np.int64(self.expert),
        }

    def save(self, path: str | Path, force: bool = False) -> Path:
        """Write HDF5 (.h5/.hdf5), CSV (.csv) or NumPy (.npz), by the suffix; a file of another kind is
        replaced only with ``force``."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".h5", ".hdf5", ".csv", ".npz"):
            raise CnmpError(f"--out {path}: unknown suffix {path.suffix!r}, expected .h5, .csv or .npz")
        claim(path, PREDICTION, force, remove=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        if suffix in (".h5", ".hdf5"):
            with h5py.File(path, "w") as f:
                f.attrs["format"] = PREDICTION
                f.attrs["channels"] = json.dumps([c.to_json() for c in self.channels])
                f["t"], f["mean"], f["std"] = self.t, self.mean, self.std
                for key, value in self._expert_arrays().items():
                    f[key] = value
        elif suffix == ".csv":
            with path.open("w", newline="") as fh:
                writer = csv.writer(fh)
                writer.writerow(self.columns())
                writer.writerows(self.rows().tolist())
        elif suffix == ".npz":
            np.savez(
                path,
                t=self.t,
                mean=self.mean,
                std=self.std,
                channels=json.dumps([c.to_json() for c in self.channels]),
                **self._expert_arrays(),
            )
        return path


class Predictor:
    """A trained CNMP for conditioning and prediction, in the user's units."""

    def __init__(self, model: CNMP, spec: ModelSpec, run_dir: Path | None = None) -> None:
        self.model = model.eval()
        self.spec = spec
        self.run_dir = run_dir
        self._offsets = spec.offsets
        self.frozen = FrozenCNMP(self.model) if model.config.experts == 1 else FrozenExperts(self.model)

    def __getstate__(self) -> dict:
        """For a worker process: the model and spec; the frozen path is rebuilt there from the model."""
        return {"model": self.model, "spec": self.spec, "run_dir": self.run_dir}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["model"], state["spec"], state["run_dir"])

    @classmethod
    def load(cls, run: str | Path, device: str = "cpu") -> Predictor:
        """The best model of a run folder (or of the newest run under ``run``)."""
        found = run_folder.find_run(run)
        return cls.from_checkpoint(found / run_folder.BEST, found, device)

    @classmethod
    def from_checkpoint(cls, stem: Path, run_dir: Path | None = None, device: str = "cpu") -> Predictor:
        model, spec, _, _ = load_checkpoint(stem, device=device)
        return cls(model, spec, run_dir)

    @property
    def channels(self) -> list[Channel]:
        return self.spec.sm_channels

    def _normalize(self, obs: Observation, gamma: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """One observation under gamma (P,) in network units -> y and mask (D,) in network units, y zero
        where unobserved."""
        D = self.spec.config.sm_dim
        values = np.zeros(D, dtype=np.float32)
        mask = np.zeros(D, dtype=np.float32)
        for k, c in enumerate(self.spec.sm_channels):
            if c.name in obs.values:
                sl = slice(self._offsets[k], self._offsets[k + 1])
                values[sl] = obs.values[c.name]
                mask[sl] = 1.0
        return self.spec.norm.sm(values, obs.t, gamma) * mask, mask

    def _check_inputs(self, params, image) -> None:
        spec = self.spec
        if spec.param_channels and params is None:
            raise CnmpError(
                f"this model needs --params {','.join(c.name + '=...' for c in spec.param_channels)}"
            )
        if spec.image_channel is not None and image is None:
            raise CnmpError(
                f"this model needs an image for channel {spec.image_channel.name!r} (e.g. --demo NAME)"
            )

    def condition(
        self,
        conditions: list[Observation] = (),
        params: np.ndarray | None = None,
        image: np.ndarray | None = None,
    ) -> Conditioned:
        """A conditioning to add observations to one at a time (the control loop's O(1) update)."""
        self._check_inputs(params, image)
        spec = self.spec
        gamma = None
        if params is not None and spec.param_channels:
            gamma = spec.norm.params(params)
        live = Conditioned(self, self.frozen.condition(self.frozen.context(gamma, image)), gamma)
        if conditions:
            y, mask = zip(*(self._normalize(obs, gamma) for obs in conditions), strict=True)
            live.conditioning.add_many(np.array([obs.t for obs in conditions]), np.stack(y), np.stack(mask))
        return live

    def predict(
        self,
        conditions: list[Observation],
        t: np.ndarray | int = 200,
        params: np.ndarray | None = None,
        image: np.ndarray | None = None,
        sigma_lw: float | None = None,
    ) -> Prediction:
        """Condition on ``conditions`` and predict at phases ``t`` ((m,) array, or a count over [0, 1]).

        ``params`` (P,) are the task parameters gamma, ``image`` (H, W[, C]) uint8 the image channel;
        ``sigma_lw`` changes the aggregation width at query time (math.inf: the plain mean).
        """
        if not conditions:
            raise CnmpError("no condition given, expected at least one (e.g. --cond t=0,x=0,y=0.1)")
        return self.condition(conditions, params, image).predict(t, sigma_lw=sigma_lw)


class Conditioned:
    """A predictor conditioned on a set of observations that can grow and shrink, in the user's units."""

    def __init__(
        self, predictor: Predictor, conditioning: Conditioning | ExpertConditioning, gamma: np.ndarray | None
    ) -> None:
        self.predictor = predictor
        self.conditioning = conditioning
        self.gamma = gamma  # (P,) in network units, or None

    def add(self, obs: Observation) -> int:
        """Condition on ``obs`` too; returns a handle for ``remove``."""
        return self.conditioning.add(obs.t, *self.predictor._normalize(obs, self.gamma))

    def remove(self, handle: int) -> None:
        self.conditioning.remove(handle)

    def predict(
        self, t: np.ndarray | int = 200, now: Observation | None = None, sigma_lw: float | None = None
    ) -> Prediction:
        """Predict at phases ``t``; ``now`` is an observation counted in this call only."""
        spec = self.predictor.spec
        query = np.linspace(0.0, 1.0, t) if isinstance(t, int) else np.asarray(t, dtype=np.float64)
        width = spec.config.sigma_lw if sigma_lw is None else sigma_lw
        width = None if width is None or math.isinf(width) else width
        conditioning = self.conditioning
        extra = extra_values = handle = None
        if now is not None:
            if width is None:
                extra_values = (now.t, *self.predictor._normalize(now, self.gamma))
                extra = conditioning.encode(*extra_values)
            else:
                handle = self.add(now)
        try:
            out = conditioning.predict(query, extra, width, extra_values)
        finally:
            if handle is not None:
                self.remove(handle)
        if not isinstance(conditioning, ExpertConditioning):
            mean, std = self._user_units(*out, query)
            return Prediction(query, mean, std, list(spec.sm_channels))
        mu, sigma, probs = out
        chosen = int(np.argmax(probs))  # the expert followed must be finite; the others are shown as they are
        pairs = zip(mu, sigma, strict=True)
        parts = [self._user_units(m, s, query, check=k == chosen) for k, (m, s) in enumerate(pairs)]
        means, stds = np.stack([p[0] for p in parts]), np.stack([p[1] for p in parts])
        channels = list(spec.sm_channels)
        return Prediction(query, means[chosen], stds[chosen], channels, means, stds, probs, chosen)

    def _user_units(
        self, mu: np.ndarray, sigma: np.ndarray, query: np.ndarray, check: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """mu, sigma (m, D) in network units -> mean, std (m, D) float64 in the user's; ``check``: one error
        line where they are not finite."""
        mean, std = self.predictor.spec.norm.sm_back(mu, sigma, query, self.gamma)
        if check and not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std))):
            raise CnmpError("the model predicted NaN or Inf; the checkpoint may be corrupt")
        return mean.astype(np.float64), std.astype(np.float64)


class Ensemble:
    """Several CNMPs trained on the same data (other training seeds) that predict as one: the moment-matched
    Gaussian of their equally weighted mixture, mean = the members' mean of mu and variance = the mean of
    (sigma^2 + mu^2) less mean^2 (deep ensembles, Lakshminarayanan et al. 2017). It conditions, predicts and
    drives ``cnmp execute`` wherever a ``Predictor`` does, at the members' summed cost. Members of K > 1
    experts (all of the same K) are matched mode by mode: the first member's experts are the modes, and
    each other member's experts are assigned one to each mode (the assignment whose means lie nearest the
    modes', in units of the data's sd), so that a mode's mixture takes one expert of every member; a
    mode's probability is the mean of its members'."""

    def __init__(self, members: list[Predictor]) -> None:
        first = members[0]
        for other in members[1:]:
            if other.spec.config.experts != first.spec.config.experts:
                raise CnmpError(
                    f"{other.run_dir}: an ensemble member of {other.spec.config.experts} experts beside "
                    f"{first.run_dir} of {first.spec.config.experts}, expected members of one model.experts"
                )
            mine, theirs = first.spec, other.spec
            if (mine.sm_channels, mine.param_channels, mine.image_channel) != (
                theirs.sm_channels,
                theirs.param_channels,
                theirs.image_channel,
            ):
                raise CnmpError(
                    f"{other.run_dir}: an ensemble member has other channels than {first.run_dir}, "
                    "expected runs trained on the same data"
                )
        self.members = members
        self.spec = first.spec
        self.run_dir = first.run_dir

    @property
    def channels(self) -> list[Channel]:
        return self.spec.sm_channels

    def condition(
        self,
        conditions: list[Observation] = (),
        params: np.ndarray | None = None,
        image: np.ndarray | None = None,
    ) -> EnsembleConditioned:
        """Every member conditioned on the same observations (see ``Predictor.condition``)."""
        return EnsembleConditioned([m.condition(conditions, params, image) for m in self.members])

    predict = Predictor.predict  # conditions through ``self.condition``, then predicts


class EnsembleConditioned:
    """An ensemble's members conditioned alike; observations are added to and removed from all at once."""

    def __init__(self, members: list[Conditioned]) -> None:
        self.members = members
        self._handles: dict[int, list[int]] = {}
        self._next = 0

    def add(self, obs: Observation) -> int:
        self._next += 1
        self._handles[self._next] = [m.add(obs) for m in self.members]
        return self._next

    def remove(self, handle: int) -> None:
        for member, own in zip(self.members, self._handles.pop(handle), strict=True):
            member.remove(own)

    def predict(
        self, t: np.ndarray | int = 200, now: Observation | None = None, sigma_lw: float | None = None
    ) -> Prediction:
        """The mixture's mean and std (m, D) at phases ``t`` (see ``Conditioned.predict``); of members of
        several experts, each mode's (see ``Ensemble``)."""
        parts = [m.predict(t, now, sigma_lw) for m in self.members]
        if parts[0].expert_probs is None:
            return Prediction(parts[0].t, *_moment_matched(parts), parts[0].channels)
        scale = self.members[0].predictor.spec.norm.sm_std  # (D,)
        first = parts[0].expert_means
        orders = [np.arange(len(first))] + [match_modes(first, p.expert_means, scale) for p in parts[1:]]
        modes = [
            [p.of_expert(int(order[k])) for p, order in zip(parts, orders, strict=True)]
            for k in range(len(first))
        ]
        matched = [_moment_matched(mode) for mode in modes]
        probs = np.array([np.mean([p.expert_probs[p.expert] for p in mode]) for mode in modes])
        means, stds = np.stack([m for m, _ in matched]), np.stack([s for _, s in matched])
        chosen = int(np.argmax(probs))
        if not (np.all(np.isfinite(means[chosen])) and np.all(np.isfinite(stds[chosen]))):
            raise CnmpError("the ensemble's chosen mode is NaN or Inf; a member's checkpoint may be corrupt")
        return Prediction(
            parts[0].t, means[chosen], stds[chosen], parts[0].channels, means, stds, probs, chosen
        )


def match_modes(modes: np.ndarray, means: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Which of ``means`` (K, m, D) goes to each of ``modes`` (K, m, D): a permutation (K,), the one whose
    summed mean squared distance in units of ``scale`` (D,) is least (a non-finite expert lies farthest)."""
    from scipy.optimize import linear_sum_assignment

    far = np.mean(((modes[:, None] - means[None]) / scale) ** 2, axis=(2, 3))  # (K modes, K experts)
    far = np.where(np.isfinite(far), far, np.finfo(np.float64).max / (len(far) + 1))
    return linear_sum_assignment(far)[1]


def _moment_matched(parts: list[Prediction]) -> tuple[np.ndarray, np.ndarray]:
    """The mean and std (m, D) of the equal mixture of ``parts``' Gaussians."""
    mean = np.mean([p.mean for p in parts], axis=0)
    second = np.mean([p.std**2 + p.mean**2 for p in parts], axis=0)
    return mean, np.sqrt(np.maximum(second - mean**2, 0.0))


def load_predictor(run: str | Path, members: list[str | Path] = ()) -> Predictor | Ensemble:
    """The best model of ``run`` (see ``Predictor.load``), or, with ``members`` (other runs trained on the
    same data), the ensemble of all of them."""
    first = Predictor.load(run)
    return Ensemble([first, *(Predictor.load(m) for m in members)]) if members else first
