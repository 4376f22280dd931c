"""``ModelSpec``: what a trained model needs besides its weights, and ``build_spec``, which derives it from a
demonstration file: the channels, the input sizes, the normalization and the ranges seen in training."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from cnmp_cli.data.files import check_name
from cnmp_cli.data.format import SM_ROLES, Channel, DemoSet, offsets
from cnmp_cli.errors import CnmpError
from cnmp_cli.model.cnmp import CNMPConfig
from cnmp_cli.model.normalizer import Normalizer


@dataclass
class ModelSpec:
    """What a trained model needs besides its weights: architecture, channels, normalization.

    ``norm`` maps the user's units to the network's and back.
    """

    config: CNMPConfig
    sm_channels: list[Channel]
    param_channels: list[Channel]
    image_channel: Channel | None
    norm: Normalizer
    task: str = ""
    duration_s: float = 1.0  # mean length of the training demos, to run a movement at its taught speed
    sm_range: np.ndarray | None = None  # (2, D) smallest and largest SM value seen in training
    param_range: np.ndarray | None = None  # (2, P) smallest and largest gamma seen in training

    def outside_training(self, gamma: np.ndarray, margin: float = 0.1) -> list[str]:
        """The task parameters of ``gamma`` (P,) beyond the training range widened by ``margin`` of its
        span: "name=value (trained on [lo, hi])" each."""
        if self.param_range is None:
            return []
        low, high = self.param_range
        span = np.maximum(high - low, 1e-9)
        names = [
            c.name if c.dim == 1 else f"{c.name}[{i}]" for c in self.param_channels for i in range(c.dim)
        ]
        return [
            f"{n}={g:g} (trained on [{lo:g}, {hi:g}])"
            for n, g, lo, hi, w in zip(names, np.asarray(gamma, dtype=float), low, high, span, strict=True)
            if not lo - margin * w <= g <= hi + margin * w
        ]

    @property
    def offsets(self) -> np.ndarray:
        """Where each SM channel starts in the SM vector, (n_channels + 1,)."""
        return offsets(self.sm_channels)

    def to_json(self) -> dict:
        return {
            "model": self.config.to_json(),
            "sm_channels": [c.to_json() for c in self.sm_channels],
            "param_channels": [c.to_json() for c in self.param_channels],
            "image_channel": self.image_channel.to_json() if self.image_channel else None,
            "normalization": self.norm.to_json(),
            "task": self.task,
            "duration_s": self.duration_s,
            "sm_range": self.sm_range.tolist() if self.sm_range is not None else None,
            "param_range": self.param_range.tolist() if self.param_range is not None else None,
        }

    @staticmethod
    def from_json(data: dict, where: str) -> ModelSpec:
        try:
            spec = ModelSpec(
                config=CNMPConfig.from_json(data["model"]),
                sm_channels=[Channel.from_json(c, where) for c in data["sm_channels"]],
                param_channels=[Channel.from_json(c, where) for c in data["param_channels"]],
                image_channel=Channel.from_json(data["image_channel"], where)
                if data["image_channel"]
                else None,
                norm=Normalizer.from_json(data["normalization"]),
                task=data.get("task", "") or "",
                duration_s=float(data.get("duration_s", 1.0)),
                sm_range=np.asarray(data["sm_range"], dtype=np.float32) if data.get("sm_range") else None,
                param_range=np.asarray(data["param_range"], dtype=np.float32)
                if data.get("param_range")
                else None,
            )
        except ValidationError as exc:
            err = exc.errors()[0]
            key = ".".join(str(p) for p in err["loc"])
            raise CnmpError(f"{where}: model.{key}={err.get('input')!r}: {err['msg']}") from exc
        except (KeyError, TypeError) as exc:
            raise CnmpError(f"{where}: not a cnmp model description (missing {exc})") from exc
        except ValueError as exc:  # e.g. a ragged array
            raise CnmpError(f"{where}: not a cnmp model description ({exc})") from exc
        wrong = spec.norm.shape_error(spec.config.sm_dim, spec.config.param_dim)
        if wrong:
            raise CnmpError(f"{where}: normalization.{wrong}")
        spec.check(where)
        return spec

    def check(self, where: str) -> None:
        """One error line for what a model description must not hold: channels named twice or of the wrong
        role, a task name that is no plain name, statistics that are not finite positive scales."""
        image = [self.image_channel] if self.image_channel else []
        names = [c.name for c in (*self.sm_channels, *self.param_channels, *image)]
        twice = [n for n in names if names.count(n) > 1]
        if twice:
            raise CnmpError(f"{where}: channel {twice[0]!r} is named twice")
        groups = ((self.sm_channels, SM_ROLES), (self.param_channels, ("param",)), (image, ("image",)))
        for group, allowed in groups:
            for c in group:
                if c.role not in allowed:
                    raise CnmpError(f"{where}: channel {c.name!r} has role {c.role!r}, expected {allowed[0]}")
        if self.task:
            check_name(self.task, f"{where}: task")
        for key in ("sm_std", "param_std"):
            std = getattr(self.norm, key, None)
            if std is not None and not (np.all(np.isfinite(std)) and np.all(np.asarray(std) > 0)):
                raise CnmpError(f"{where}: normalization.{key} holds {std!r}, expected finite scales > 0")


def build_spec(demos: DemoSet, model: dict, task: str, train_demos: list | None = None) -> ModelSpec:
    """What the data decides of a model for ``demos``: the architecture ``model`` (the ``model.*`` settings)
    sized to its channels, and the normalization and ranges over ``train_demos`` (by default the training
    split); ``task`` names it."""
    images = demos.by_role("image")
    if len(images) > 1:
        raise CnmpError(f"{demos.path}: {len(images)} image channels, the model takes at most one")
    params = demos.by_role("param")
    train_demos = train_demos or demos.split("train") or demos.demos
    sm_channels = demos.sm_channels
    config = CNMPConfig(
        **model,
        sm_dim=sum(c.dim for c in sm_channels),
        param_dim=sum(c.dim for c in params),
        image_shape=tuple(train_demos[0].obs[images[0].name].shape[1:]) if images else None,
    )
    norm = Normalizer.fit(
        np.concatenate([d.sm(sm_channels) for d in train_demos]),
        offsets(sm_channels),
        np.stack([d.params for d in train_demos]) if params else None,
    )
    if (params and config.param_trend) or config.prior != "none":
        norm = norm.with_param_trend(
            [d.phase() for d in train_demos],
            [d.sm(sm_channels) for d in train_demos],
            np.stack([d.params for d in train_demos]) if params and config.param_trend else None,
        )
    return ModelSpec(
        config,
        sm_channels,
        params,
        images[0] if images else None,
        norm,
        task=task,
        duration_s=float(np.mean([d.t[-1] - d.t[0] for d in train_demos])),
        sm_range=np.stack(
            [
                np.min([d.sm(sm_channels).min(0) for d in train_demos], axis=0),
                np.max([d.sm(sm_channels).max(0) for d in train_demos], axis=0),
            ]
        ).astype(np.float32),
        param_range=np.stack(
            [np.min([d.params for d in train_demos], axis=0), np.max([d.params for d in train_demos], axis=0)]
        ).astype(np.float32)
        if params
        else None,
    )
