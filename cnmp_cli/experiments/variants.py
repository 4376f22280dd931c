"""Variants of an experiment's CNMP (``cnmp reproduce --variant NAME``): the thesis's own network, and the
default with one departure from the thesis removed, each run as the default is and reported beside it.

A variant's overrides go onto every CNMP the experiment trains (after the task's config and the
experiment's own overrides); a model that only exists as a departure (§7.1's experts) is not trained in
a variant run. A variant that changes nothing of an experiment's CNMP is not one of its departures: its
run stops at the experiment's first training (``NotADeparture``), which decides it, and the study goes on
without it. Its seeds' reports
lie under ``OUT/<experiment>/variants/<name>/``, and ``OUT/<experiment>/ablations.md`` puts every
variant's figures beside the default's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from cnmp_cli.errors import CnmpError

THESIS_SIZE = ("model.hidden=128", "model.encoder_layers=2", "model.query_layers=2", "model.latent=128")


@dataclass(frozen=True)
class Variant:
    """A named change of an experiment's CNMP: Hydra ``overrides`` and, with ``single``, one model where
    the experiment trains an ensemble."""

    name: str
    words: str  # what the variant is, for the reports
    overrides: tuple[str, ...] = ()
    single: bool = False


THESIS = Variant(
    "thesis",
    "the thesis's CNMP: its network (encoder and query network of the size the thesis gives for §7.1, "
    "PyTorch's initialization), the plain standardization (no γ trend, no prior), the plain Gaussian NLL, "
    "no bend or observation noise, the flattened image head, one model (no ensemble, no experts); what "
    "stays the default's is the training budget and regime: its optimizer, learning-rate schedule, batches "
    "and targets per sample (the thesis trained on one sample per step at a lower learning rate), its "
    "steps, observations that sometimes show a subset of the channels, the checkpoint of the lowest "
    "validation error and the floor on σ",
    (
        *THESIS_SIZE,
        "model.time_init=0",
        "model.value_init=0",
        "model.param_trend=false",
        "model.prior=none",
        "model.start_at_prior=false",
        "model.image_head=flatten",
        "model.experts=1",
        "trainer.beta_nll=0",
        "trainer.bend_noise=0",
        "trainer.bend_nearest=false",
        "trainer.obs_noise=0",
    ),
    single=True,
)
VARIANTS = {
    v.name: v
    for v in (
        THESIS,
        Variant("no-time-init", "PyTorch's initialization on t", ("model.time_init=0",)),
        Variant("no-steep-units", "PyTorch's initialization on the observed values", ("model.value_init=0",)),
        Variant("no-bend-noise", "no bend noise", ("trainer.bend_noise=0", "trainer.bend_nearest=false")),
        Variant("no-beta-nll", "the plain Gaussian NLL", ("trainer.beta_nll=0",)),
        Variant("no-param-trend", "the plain standardization of γ", ("model.param_trend=false",)),
        Variant("no-keypoints", "the flattened image head", ("model.image_head=flatten",)),
        Variant("thesis-size", "the network size the thesis gives for §7.1", THESIS_SIZE),
        Variant("no-ensemble", "one CNMP instead of the ensemble", single=True),
    )
}


def variant_text(variant: Variant) -> str:
    """The line a variant's reports open with."""
    overrides = f" (`{' '.join(variant.overrides)}`)" if variant.overrides else ""
    return f"Variant **{variant.name}**: {variant.words}{overrides}."


class NotADeparture(CnmpError):
    """The variant changes nothing of the experiment's CNMP."""


def reports_folder(folder: Path, variant: str | None) -> Path:
    """Where an experiment folder's report across seeds lies: ``folder`` for the default (None), else
    ``folder/variants/<variant>``."""
    return folder if variant is None else folder / "variants" / variant


def resolve_variant(name: str | None) -> Variant | None:
    """The variant called ``name`` (None: the default); one clear error for an unknown name."""
    if name in (None, "default"):
        return None
    if name not in VARIANTS:
        raise CnmpError(f"--variant {name}: unknown, expected default or one of {', '.join(VARIANTS)}")
    return VARIANTS[name]


def changes(without: dict, with_variant: dict, has_params: bool) -> bool:
    """Whether a variant changes a training whose validated config is ``without`` and, with the variant's
    overrides, ``with_variant`` (each {"model": ..., "trainer": ...}); ``has_params``: the data has task
    parameters (without them ``model.param_trend`` does nothing), and without bend noise
    ``trainer.bend_nearest`` does nothing."""

    def effective(cfg: dict) -> dict:
        model, trainer = dict(cfg["model"]), dict(cfg["trainer"])
        if not has_params:
            model.pop("param_trend", None)
        if not trainer.get("bend_noise"):
            trainer.pop("bend_nearest", None)
        return {"model": model, "trainer": trainer}

    return effective(without) != effective(with_variant)


def write_ablations(folder: Path, default: list[dict], variants: dict[str, dict]) -> Path:
    """``folder/ablations.md``: every summary figure of the default (its combined rows ``default``) beside
    each variant's of ``variants`` ({name: {"rows": combined rows, "seconds": s, "trainings": n}}, or {} for a
    variant that changes nothing of this experiment's CNMP)."""
    names = [n for n in VARIANTS if variants.get(n)]
    skipped = [n for n in VARIANTS if n in variants and not variants[n]]
    lines = [
        f"# {folder.name}: the default beside its variants",
        "",
        "Each variant is the default with the change named below, trained on the same recordings with the "
        "same training seeds and evaluated on the same test episodes (`cnmp reproduce "
        f"{folder.name} --variant NAME`); its seeds' reports are under `variants/NAME/`.",
        "",
    ]
    lines += [f"- **{n}**: {VARIANTS[n].words}; {run_time(variants[n])}." for n in names]
    if skipped:
        lines.append(
            f"- Not departures of this experiment's CNMP (they change nothing of it): {', '.join(skipped)}."
        )
    lines += [
        "",
        "| figure | default | " + " | ".join(names) + " |",
        "| --- | --- |" + " --- |" * len(names),
    ]
    for row in default:
        cells = [cell(variants[n]["rows"], row["metric"]) for n in names]
        lines.append(f"| {row['metric']} | {row['cnmp']} | " + " | ".join(cells) + " |")
    path = folder / "ablations.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def cell(rows: list[dict], metric: str) -> str:
    """The CNMP's text in the row of a variant's ``rows`` that is the figure ``metric`` ("" where none is)."""
    return next((row["cnmp"] for row in rows if row["metric"] == metric), "")


def run_time(variant: dict) -> str:
    """A variant run's time and trainings, as the table across experiments states them."""
    n = variant["trainings"]
    return f"{variant['seconds']:.0f} s, {n} CNMP training{'s' if n != 1 else ''}"
