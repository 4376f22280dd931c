"""§7.2: the convolutional CNMP avoids walls it only sees in a top-down image."""

from __future__ import annotations

import numpy as np

from cnmp_cli.baselines import GMRBaseline, ProMPBaseline
from cnmp_cli.errors import CnmpError
from cnmp_cli.experiments.metrics import avoids_walls
from cnmp_cli.experiments.report import TEST_SEED, Context, experiment, pct, pyplot, quick_steps
from cnmp_cli.experiments.stats import Count
from cnmp_cli.predict import Observation
from cnmp_cli.tasks.synthetic import Rooms

INTERMEDIATE = (0.3, 0.7)  # the phases between which a test demo's intermediate point is drawn
CONDITIONINGS = ("start + end", "intermediate + end", "one intermediate")
TEST_ROOMS = 150  # zero misses in 150 bound the rate above 97.5 % (95 % Wilson)


@experiment("rooms", "§7.2", "§7.2 Image rooms: the convolutional CNMP avoids walls it only sees in an image")
def _rooms(ctx: Context) -> None:
    plt = pyplot()
    demos = ctx.record("rooms", *((80, 10) if ctx.quick else (None, None)))
    predictor = ctx.train(demos, quick_steps(ctx, 800))
    channels = demos.sm_channels
    train_demos = demos.split("train")
    phases = [d.phase() for d in train_demos]
    paths = [d.sm(channels) for d in train_demos]
    promp, gmr = ProMPBaseline(phases, paths), GMRBaseline(phases, paths, n_components=4)
    test = ctx.record_test("rooms", 20 if ctx.quick else TEST_ROOMS).split("test")  # never validated on
    fig, axes = plt.subplots(3, 4, figsize=(12, 9), sharex=True, sharey=True)
    models = {"CNMP": predictor, "ProMP": promp, "GMR": gmr}
    valid = demos.split("valid")
    valid_clear, _ = avoidance(models, valid, channels, np.random.default_rng([ctx.seed, 2]), demos.path)
    clear, errors = avoidance(models, test, channels, np.random.default_rng(ctx.seed), demos.path, axes)
    axes[0, 0].legend(fontsize=7)
    size = next(c for c in demos.channels if c.name == "image").shape[0]
    ctx.results["protocol"] = {
        "train_rooms": len(train_demos),
        "valid_rooms": len(demos.split("valid")),
        "test_rooms": len(test),
        "test_seed": TEST_SEED + ctx.seed,
        "image_size": size,
        "gmr_components": gmr.n_components,
        "intermediate_phase": INTERMEDIATE,
    }
    ctx.text(
        f"{len(train_demos)} training rooms (`cnmp record rooms`: two walls of random size each, a {size} "
        f"x {size} top-down mask; {len(demos.split('valid'))} validation rooms pick the checkpoint), "
        "evaluated on "
        f"{len(test)} test rooms recorded apart (`data/test.h5`, seed {TEST_SEED + ctx.seed}: a draw "
        "disjoint from the training and validation rooms, used for nothing else). "
        "The CNMP's encoder sees the image through "
        f"its convolutional layers; ProMP and GMR ({gmr.n_components} components) see only the "
        "trajectories, so they stand for "
        "what a model that cannot see the room does. A path avoids the walls when every point is outside "
        "both (the room of each demo is stored with it). Intermediate points are at a "
        f"random phase in [{INTERMEDIATE[0]:g}, {INTERMEDIATE[1]:g}] of the test demo. The table across "
        f"experiments puts each test row after the same figure on the {len(valid)} validation rooms "
        "(their intermediate phases drawn apart).",
        "## Wall avoidance on the test rooms (Figure 7.4)",
    )
    ctx.table(
        ["conditioning", "CNMP avoids", "CNMP MAE", "ProMP avoids", "ProMP MAE", "GMR avoids", "GMR MAE"],
        [
            [c]
            + sum(
                (
                    [pct(np.mean(clear[(m, c)])), f"{np.mean(errors[(m, c)]):.3f}"]
                    for m in ("CNMP", "ProMP", "GMR")
                ),
                [],
            )
            for c in CONDITIONINGS
        ],
    )
    ctx.figure(fig, "figure_7_4.png", "Figure 7.4: test rooms; rows: the three conditionings")
    ctx.results["avoid"] = {f"{m}: {c}": float(np.mean(v)) for (m, c), v in clear.items()}
    ctx.results["mae"] = {f"{m}: {c}": float(np.mean(v)) for (m, c), v in errors.items()}
    for c in CONDITIONINGS:
        # a row where the wall-blind models avoid every room too cannot show that the image is used
        blind = all(all(clear[(m, c)]) for m in ("ProMP", "GMR"))
        label = " (the wall-blind ProMP and GMR avoid every test room too: the row does not discriminate)"
        for kind, avoided, n in (("valid", valid_clear, len(valid)), ("test", clear, len(test))):
            ctx.compare(
                f"{kind} rooms avoided, {c}" + (label if blind and kind == "test" else ""),
                Count(sum(avoided[("CNMP", c)]), n),
                "all shown configurations" if kind == "test" else "",
                {m: Count(sum(avoided[(m, c)]), n) for m in ("ProMP", "GMR")},
            )


def avoidance(
    models: dict, rooms: list, channels: list, rng: np.random.Generator, path, axes=None
) -> tuple[dict[tuple[str, str], list[bool]], dict[tuple[str, str], list[float]]]:
    """Per (model, conditioning): whether each of the demos ``rooms`` is avoided by the model's mean, and
    its mean absolute error, conditioned on its start and end, an intermediate point (its phase drawn by
    ``rng``) and the end, or that point alone; the first four drawn on ``axes`` (3 x 4) where given."""
    clear = {(m, c): [] for m in models for c in CONDITIONINGS}
    errors = {key: [] for key in clear}
    for v, d in enumerate(rooms):
        if "room" not in d.scene:
            raise CnmpError(
                f"{path}: {d.name} has no stored scene (recorded by an older cnmp); delete the file"
            )
        room = d.scene["room"]
        xy, phase = d.sm(channels), d.phase()
        k = int(rng.integers(int(INTERMEDIATE[0] * len(phase)), int(INTERMEDIATE[1] * len(phase))))
        points = dict(zip(CONDITIONINGS, ([0, len(phase) - 1], [k, len(phase) - 1], [k]), strict=True))
        for c, (cond_name, idx) in enumerate(points.items()):
            obs = [Observation(float(phase[i]), {"x": xy[i, :1], "y": xy[i, 1:]}) for i in idx]
            conds = [(float(phase[i]), xy[i], np.ones(2)) for i in idx]
            means = {
                "CNMP": models["CNMP"].predict(obs, phase, image=d.obs["image"][0]).mean,
                "ProMP": models["ProMP"].predict(conds, phase)[0],
                "GMR": models["GMR"].predict(conds, phase),
            }
            for m, mean in means.items():
                clear[(m, cond_name)].append(avoids_walls(mean, room))
                errors[(m, cond_name)].append(float(np.abs(mean - xy).mean()))
            if axes is not None and v < 4:
                ax = axes[c, v]
                Rooms().draw(ax, d.scene)
                ax.plot(xy[:, 0], xy[:, 1], "k--", lw=1, label="demo")
                ax.plot(means["CNMP"][:, 0], means["CNMP"][:, 1], color="tab:blue", lw=1.6, label="CNMP")
                ax.plot(means["ProMP"][:, 0], means["ProMP"][:, 1], color="tab:orange", lw=1, label="ProMP")
                ax.plot(xy[idx, 0], xy[idx, 1], "ko")
                ax.set_title(cond_name, fontsize=8)
                ax.set_xlim(0, 1)
                ax.set_ylim(0, 1)
    return clear, errors
