"""``cnmp reproduce``: the thesis's experiments (§7.1-§7.6 and chapter 3), each against its baselines.

Every experiment records its data, trains, evaluates and writes ``OUT/<experiment>/report.md`` with its
PNG figures and ``results.json``; ``OUT/README.md`` holds the table across experiments (this tool's
number, the thesis's, the baselines'). ``quick`` runs each with small settings (a few minutes in all);
the default settings are the thesis's (and the task configs'), and each report states its run time.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cnmp_cli.baselines import DMPBaseline, GMRBaseline, ProMPBaseline, resample
from cnmp_cli.config import compose_config
from cnmp_cli.data.format import DemoSet, load_demos
from cnmp_cli.data.tasks import Obstacle2D, Rooms
from cnmp_cli.errors import CnmpError
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.record import record
from cnmp_cli.train import train

THESIS_TABLE_7_1 = {  # (h_o, h_w): mean absolute joint errors in degrees, base .. wrist 3
    (3, 3): (0.23, 0.271, 0.173, 0.232, 0.064, 0.254),
    (3, 6): (0.158, 0.167, 0.145, 0.163, 0.061, 0.126),
    (4, 7): (0.099, 0.101, 0.269, 0.280, 0.055, 0.093),
    (7, 9): (0.719, 0.895, 3.569, 3.687, 0.156, 0.665),
    (8, 10): (1.038, 2.325, 8.879, 8.094, 0.360, 0.830),
    (9, 11): (1.861, 5.380, 17.978, 14.894, 0.590, 1.386),
}
JOINTS = ("base", "shoulder", "elbow", "wrist 1", "wrist 2", "wrist 3")
INTERPOLATION = ((3, 3), (3, 6), (4, 7))


# --- the metrics (each pinned by a test on a hand-made case) ------------------------------------------------
def avoids_obstacle(xy: np.ndarray) -> bool:
    """Whether a path (N, 2) stays outside the §7.1 obstacle (a point on or inside its edge collides)."""
    return Obstacle2D.clearance(xy) > 0


def distance_to_nearest_demo(xy: np.ndarray, demos: list[np.ndarray]) -> float:
    """Mean pointwise distance of a path (N, D) to the closest of ``demos`` (each (N, D), same phases)."""
    return float(min(np.linalg.norm(xy - d, axis=1).mean() for d in demos))


def room_of(seed: int, index: int, steps: int) -> np.ndarray:
    """The room (6,) of rooms demo ``index`` recorded with ``seed`` (``cnmp record`` draws it first)."""
    return Rooms.room_and_path(np.random.default_rng([seed, index]), np.linspace(0.0, 1.0, steps))[0]


def avoids_walls(xy: np.ndarray, room: np.ndarray) -> bool:
    """Whether a path (N, 2) stays out of both walls of ``room`` (6,)."""
    return Rooms.clearance(xy, room) > 0


def joint_errors_deg(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Mean absolute error per joint in degrees, (J,), of joint trajectories (N, J) in radians."""
    return np.degrees(np.abs(np.asarray(predicted) - np.asarray(truth)).mean(axis=0))


def containers_scene(seed: int, mass_change: bool) -> tuple[dict, list]:
    """§7.5 test episode ``seed``: scene arguments and perturbations.

    Without a mass change: a cube or cylinder, light or heavy, a mass within the category's range. With one:
    a light container that, at a random phase in [0.3, 0.7], gets the mass that makes it heavy (the
    thesis's marbles); it must then be placed at the heavy target."""
    from cnmp_cli.execute import Perturbation
    from cnmp_cli.sim.tasks import Containers

    rng = np.random.default_rng(10_000 + seed)
    shape = ("cube", "cylinder")[int(rng.integers(2))]
    light, heavy = Containers.WEIGHTS["light"], Containers.WEIGHTS["heavy"]
    if not mass_change:
        weights = Containers.WEIGHTS[("light", "heavy")[int(rng.integers(2))]]
        return {"shape": shape, "mass": float(rng.uniform(min(weights), max(weights)))}, []
    mass = float(rng.uniform(min(light), max(light)))
    added = float(rng.uniform(min(heavy), max(heavy))) - mass
    at = round(float(rng.uniform(0.3, 0.7)), 3)
    return {"shape": shape, "mass": mass}, [Perturbation("mass", [round(added, 2)], at)]


# --- the report of one experiment --------------------------------------------------------------------------
@dataclass
class Context:
    """One experiment's folder, settings and report under construction."""

    name: str
    title: str
    root: Path
    quick: bool
    seed: int
    log: Callable[[str], None]
    lines: list[str] = field(default_factory=list)
    results: dict = field(default_factory=dict)
    summary: list[dict] = field(default_factory=list)
    own_report: bool = False  # the experiment wrote report.md and results.json itself

    @property
    def out(self) -> Path:
        return self.root / self.name

    def record(
        self, task: str, n_demos=None, n_valid=None, task_args=None, file: str | None = None
    ) -> DemoSet:
        """Record (or resume, or reuse) ``task``'s demos under ``OUT/<experiment>/data``."""
        path = self.out / "data" / f"{file or task}{'-quick' if self.quick else ''}.h5"
        t0 = time.perf_counter()
        rep = record(task, path, n_demos, n_valid, seed=self.seed, task_args=task_args, commit_every_s=5.0)
        self.log(f"  recorded {path} ({rep.recorded} new demos, {time.perf_counter() - t0:.0f} s)")
        return load_demos(path)

    def train(self, demos: DemoSet, overrides: list[str], label: str = "cnmp") -> Predictor:
        """Train a CNMP on ``demos`` with the task's config plus ``overrides``; its best model."""
        task = demos.task["name"]
        run_root = self.out / "runs" / label
        cfg, raw = compose_config(
            [f"task={task}", f"task.dataset={demos.path}", f"run_dir={run_root}", *overrides]
        )
        result = train(cfg, raw, overrides)
        self.log(
            f"  trained {label}: val_mae {result.best_val_mae:.4f} at step {result.best_step}/"
            f"{result.steps}, {result.wall_s:.0f} s"
        )
        self.results.setdefault("training", {})[label] = {
            "run": str(result.run_dir),
            "steps": result.steps,
            "best_val_mae": result.best_val_mae,
            "wall_s": result.wall_s,
            "overrides": overrides,
        }
        return Predictor.load(result.run_dir)

    def text(self, *paragraphs: str) -> None:
        for paragraph in paragraphs:
            self.lines += [paragraph, ""]

    def table(self, header: list[str], rows: list[list]) -> None:
        self.lines.append("| " + " | ".join(header) + " |")
        self.lines.append("| " + " | ".join("---" for _ in header) + " |")
        self.lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
        self.lines.append("")

    def figure(self, fig, file: str, caption: str) -> None:
        import matplotlib.pyplot as plt

        self.out.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(self.out / file, dpi=100)
        plt.close(fig)
        self.lines += [f"![{caption}]({file})", "", f"*{caption}*", ""]

    def compare(self, metric: str, cnmp: str, thesis: str, baselines: dict[str, str] | None = None) -> None:
        """One row of the table across experiments."""
        self.summary.append(
            {"experiment": self.name, "metric": metric, "cnmp": cnmp, "thesis": thesis, **(baselines or {})}
        )

    def write(self, seconds: float) -> Path:
        self.out.mkdir(parents=True, exist_ok=True)
        mode = "quick settings (`--quick`)" if self.quick else "full settings"
        head = [f"# {self.title}", "", f"Run with {mode}, seed {self.seed}, in {seconds:.0f} s.", ""]
        (self.out / "report.md").write_text("\n".join(head + self.lines))
        results = {**self.results, "summary": self.summary, "seconds": seconds, "quick": self.quick}
        (self.out / "results.json").write_text(json.dumps(results, indent=1, default=_plain))
        return self.out / "report.md"


def _plain(value):
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    return str(value)


@dataclass
class Experiment:
    name: str
    section: str
    title: str
    run: Callable[[Context], None]


EXPERIMENTS: dict[str, Experiment] = {}


def experiment(name: str, section: str, title: str):
    def register(fn: Callable[[Context], None]) -> Callable[[Context], None]:
        EXPERIMENTS[name] = Experiment(name, section, title, fn)
        return fn

    return register


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _execute(predictor: Predictor, task: str, **kwargs):
    """One ``cnmp execute`` run; a run stopped by an error counts as a failure with its rollout so far."""
    from cnmp_cli.execute import execute

    try:
        return execute(None, task, predictor=predictor, **kwargs)
    except CnmpError as exc:
        if getattr(exc, "rollout", None) is None:  # refused before the arm moved: the user's error
            raise
        exc.rollout.outcome["failure"] = str(exc)
        return exc.rollout


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def _steps(ctx: Context, quick_steps: int) -> list[str]:
    return [f"trainer.steps={quick_steps}"] if ctx.quick else []


# --- §7.1 ---------------------------------------------------------------------------------------------------
@experiment("obstacle2d", "§7.1", "§7.1 Multiple modes of one skill: obstacle avoidance, CNMP against ProMP")
def _obstacle2d(ctx: Context) -> None:
    plt = _plt()
    demos = ctx.record("obstacle2d")
    predictor = ctx.train(demos, _steps(ctx, 3000))
    channels = demos.sm_channels
    train_demos = demos.split("train")
    phases = [d.phase() for d in train_demos]
    paths = [d.sm(channels) for d in train_demos]
    t = np.linspace(0.0, 1.0, 300)
    demo_paths = [
        np.stack([np.interp(t, p, y[:, k]) for k in range(2)], 1) for p, y in zip(phases, paths, strict=True)
    ]
    promp, dmp, gmr = ProMPBaseline(phases, paths), DMPBaseline(phases, paths), GMRBaseline(phases, paths)

    def predict(model: str, tc: float, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray | None] | None:
        if model == "CNMP":
            p = predictor.predict([Observation(tc, {"x": xy[:1], "y": xy[1:]})], t)
            return p.mean, p.std
        if model == "ProMP":
            return promp.predict([(tc, xy, np.ones(2))], t)
        if model == "GMR":
            return gmr.predict([(tc, xy, np.ones(2))], t), None
        if tc in (0.0, 1.0):  # a DMP is conditioned by its start or goal only
            return dmp.predict(xy if tc == 0 else None, xy if tc == 1 else None, t), None
        return None

    models = ("CNMP", "ProMP", "GMR", "DMP")
    named = {
        "avoiding point (t=0.5, x=0.5, y=0.45)": (0.5, np.array([0.5, 0.45])),
        "intermediate (t=0.2, x=0.2, y=-0.37)": (0.2, np.array([0.2, -0.37])),
        "end (t=1, x=1, y=0.13)": (1.0, np.array([1.0, 0.13])),
    }
    thesis = {"CNMP": ("avoids", "avoids", "avoids"), "ProMP": ("avoids", "fails", "fails")}
    rows, outcome = [], {}
    fig, axes = plt.subplots(len(models), 3, figsize=(12, 3 * len(models)), sharex=True, sharey=True)
    for j, (label, (tc, xy)) in enumerate(named.items()):
        for i, model in enumerate(models):
            ax = axes[i, j]
            Obstacle2D().draw(ax)
            for d in demo_paths:
                ax.plot(d[:, 0], d[:, 1], color="0.7", lw=0.8)
            pred = predict(model, tc, xy)
            if pred is None:
                ax.text(0.5, 0.0, "cannot condition\non a via-point", ha="center", va="center")
                outcome[(model, label)] = None
            else:
                mean, std = pred
                if std is not None:
                    ax.fill_between(
                        mean[:, 0], mean[:, 1] - std[:, 1], mean[:, 1] + std[:, 1], color="k", alpha=0.15
                    )
                ok = avoids_obstacle(mean)
                outcome[(model, label)] = ok
                ax.plot(mean[:, 0], mean[:, 1], color="k" if ok else "tab:red", lw=1.6)
            ax.plot(*xy, "ko")
            ax.set_aspect("equal")
            ax.set_title(f"{model}: {label}", fontsize=8)
    for model in models:
        verdicts = [outcome[(model, label)] for label in named]
        rows.append(
            [model]
            + ["n/a" if v is None else ("avoids" if v else "**collides**") for v in verdicts]
            + [" / ".join(thesis.get(model, ("-",) * 3))]
        )
    ctx.text(
        "Six demonstrations (three above, three below the obstacle, `cnmp record obstacle2d`) train the CNMP "
        "(encoder and query networks 2 x 128), a ProMP (31 basis functions, sigma 0.05), a GMR (2-component "
        "mixture over whole demos) and a DMP (on the mean demo; start/goal conditioning only).",
    )
    ctx.text("## The thesis's conditions (Figure 7.2)")
    ctx.table(["model", *named, "thesis (same order)"], rows)
    ctx.figure(
        fig, "figure_7_2.png", "Figure 7.2: the predicted mean (black: avoids, red: collides) and ±1 sd"
    )

    # 100 random conditions near the demonstrations
    rng = np.random.default_rng(ctx.seed)
    n = 20 if ctx.quick else 100
    conditions = []
    for _ in range(n):
        d = demo_paths[int(rng.integers(len(demo_paths)))]
        k = int(rng.integers(len(t)))
        conditions.append((float(t[k]), d[k] + np.array([0.0, rng.normal(0.0, 0.03)])))
    random_rows, stats = [], {}
    for model in ("CNMP", "ProMP", "GMR"):
        means = [predict(model, tc, xy)[0] for tc, xy in conditions]
        avoid = float(np.mean([avoids_obstacle(m) for m in means]))
        dist = [distance_to_nearest_demo(m, demo_paths) for m in means]
        stats[model] = {
            "avoid_fraction": avoid,
            "distance_median": float(np.median(dist)),
            "distance_max": max(dist),
        }
        random_rows.append([model, _pct(avoid), f"{np.median(dist):.3f}", f"{max(dist):.3f}"])
    ctx.text(
        f"## {n} random conditions near the demonstrations",
        "Each is a point of a random training demo at a random phase, its y moved by N(0, 0.03^2). "
        "The DMP is "
        "left out (it cannot be conditioned on a via-point). Distance: mean pointwise distance of the "
        "predicted mean to the nearest demonstration.",
    )
    ctx.table(["model", "avoid the obstacle", "distance to nearest demo (median)", "(max)"], random_rows)
    ctx.results.update({"named": {f"{m}: {c}": v for (m, c), v in outcome.items()}, "random": stats})
    end, mid = list(named)[2], list(named)[1]

    def verdict(model, label):
        v = outcome[(model, label)]
        return "n/a" if v is None else ("avoids" if v else "collides")

    ctx.compare(
        "Fig. 7.2 intermediate / end condition",
        f"{verdict('CNMP', mid)} / {verdict('CNMP', end)}",
        "CNMP avoids / avoids; ProMP fails / fails",
        {m: f"{verdict(m, mid)} / {verdict(m, end)}" for m in ("ProMP", "GMR", "DMP")},
    )
    ctx.compare(
        f"avoiding fraction, {n} random conditions",
        _pct(stats["CNMP"]["avoid_fraction"]),
        "not reported",
        {m: _pct(stats[m]["avoid_fraction"]) for m in ("ProMP", "GMR")} | {"DMP": "n/a"},
    )


# --- §7.2 ---------------------------------------------------------------------------------------------------
@experiment("rooms", "§7.2", "§7.2 Image rooms: the convolutional CNMP avoids walls it only sees in an image")
def _rooms(ctx: Context) -> None:
    plt = _plt()
    demos = ctx.record("rooms", *((150, 20) if ctx.quick else (None, None)))
    predictor = ctx.train(demos, _steps(ctx, 1500))
    channels = demos.sm_channels
    train_demos = demos.split("train")
    phases = [d.phase() for d in train_demos]
    paths = [d.sm(channels) for d in train_demos]
    promp, gmr = ProMPBaseline(phases, paths), GMRBaseline(phases, paths, n_components=4)
    rng = np.random.default_rng(ctx.seed)
    valid = demos.split("valid")
    conditionings = ("start + end", "intermediate + end", "one intermediate")
    clear = {(m, c): [] for m in ("CNMP", "ProMP", "GMR") for c in conditionings}
    errors = {key: [] for key in clear}
    fig, axes = plt.subplots(3, 4, figsize=(12, 9), sharex=True, sharey=True)
    for v, d in enumerate(valid):
        room = room_of(ctx.seed, int(d.name.split("_")[1]), d.num_samples)
        xy, phase = d.sm(channels), d.phase()
        k = int(rng.integers(int(0.3 * len(phase)), int(0.7 * len(phase))))
        points = {
            "start + end": [0, len(phase) - 1],
            "intermediate + end": [k, len(phase) - 1],
            "one intermediate": [k],
        }
        for c, (cond_name, idx) in enumerate(points.items()):
            obs = [Observation(float(phase[i]), {"x": xy[i, :1], "y": xy[i, 1:]}) for i in idx]
            conds = [(float(phase[i]), xy[i], np.ones(2)) for i in idx]
            means = {
                "CNMP": predictor.predict(obs, phase, image=d.obs["image"][0]).mean,
                "ProMP": promp.predict(conds, phase)[0],
                "GMR": gmr.predict(conds, phase),
            }
            for m, mean in means.items():
                clear[(m, cond_name)].append(avoids_walls(mean, room))
                errors[(m, cond_name)].append(float(np.abs(mean - xy).mean()))
            if v < 4:
                ax = axes[c, v]
                Rooms().draw(ax, d)
                ax.plot(xy[:, 0], xy[:, 1], "k--", lw=1, label="demo")
                ax.plot(means["CNMP"][:, 0], means["CNMP"][:, 1], color="tab:blue", lw=1.6, label="CNMP")
                ax.plot(means["ProMP"][:, 0], means["ProMP"][:, 1], color="tab:orange", lw=1, label="ProMP")
                ax.plot(xy[idx, 0], xy[idx, 1], "ko")
                ax.set_title(cond_name, fontsize=8)
                ax.set_xlim(0, 1)
                ax.set_ylim(0, 1)
    axes[0, 0].legend(fontsize=7)
    ctx.text(
        f"{len(train_demos)} training rooms (`cnmp record rooms`: two walls of random size each, a 32 x 32 "
        f"top-down mask), evaluated on {len(valid)} held-out rooms. "
        "The CNMP's encoder sees the image through "
        "its convolutional layers; ProMP and GMR (4 components) see only the trajectories, so they stand for "
        "what a model that cannot see the room does. A path avoids the walls when every point is outside "
        "both (the rooms are regenerated exactly from the recording seed). Intermediate points are at a "
        "random phase in [0.3, 0.7] of the held-out demo.",
        "## Wall avoidance on held-out rooms (Figure 7.4)",
    )
    ctx.table(
        ["conditioning", "CNMP avoids", "CNMP MAE", "ProMP avoids", "ProMP MAE", "GMR avoids", "GMR MAE"],
        [
            [c]
            + sum(
                (
                    [_pct(np.mean(clear[(m, c)])), f"{np.mean(errors[(m, c)]):.3f}"]
                    for m in ("CNMP", "ProMP", "GMR")
                ),
                [],
            )
            for c in conditionings
        ],
    )
    ctx.figure(fig, "figure_7_4.png", "Figure 7.4: held-out rooms; rows: the three conditionings")
    ctx.results["avoid"] = {f"{m}: {c}": float(np.mean(v)) for (m, c), v in clear.items()}
    ctx.results["mae"] = {f"{m}: {c}": float(np.mean(v)) for (m, c), v in errors.items()}
    for c in conditionings:
        ctx.compare(
            f"held-out rooms avoided, {c}",
            _pct(np.mean(clear[("CNMP", c)])),
            "all shown configurations",
            {m: _pct(np.mean(clear[(m, c)])) for m in ("ProMP", "GMR")},
        )


# --- §7.3 ---------------------------------------------------------------------------------------------------
MOVE = [0.06, 0.0]  # the floor-side obstacle moves 6 cm into the room (across the path) ...
MOVE_AT = 0.3  # ... at this phase
VISUAL_DEMOS = 1500  # in scenes of 3 paths: see the report's text for why not the thesis's 500
VISUAL_PATHS_PER_SCENE = 3


def visual_scene(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The room (6,) and place target (x, y) that ``cnmp execute --task ur10-visual --seed SEED`` draws."""
    from cnmp_cli.sim.tasks import Visual

    room, path = Visual.scene(np.random.default_rng(seed))
    return room, path[-1]


@experiment(
    "ur10-visual", "§7.3", "§7.3 Dynamic visual conditioning: the UR10 avoids obstacles moved mid-run"
)
def _visual(ctx: Context) -> None:
    from cnmp_cli.execute import Perturbation
    from cnmp_cli.sim.tasks import Visual

    plt = _plt()
    demos = ctx.record(
        "ur10-visual",
        *((12, 2) if ctx.quick else (VISUAL_DEMOS, None)),
        task_args={"paths_per_scene": VISUAL_PATHS_PER_SCENE},
    )
    predictor = ctx.train(demos, _steps(ctx, 300))
    n_train = len(demos.split("train"))
    place_z = float(np.mean([d.obs["tcp"][-1, 2] for d in demos.split("train")]))
    seeds = range(1) if ctx.quick else range(10)
    rows, wins = [], {"still": 0, "moved": 0}
    crossed = {"still": 0, "moved": 0}
    shown, rooms = {}, {}
    for seed in seeds:
        # the scene's place target (its x is drawn per scene, independently of the obstacles): as in
        # §7.2's start + end conditioning, the CNMP is given it at t = 1, besides the measured start
        rooms[seed], target = visual_scene(1000 + seed)
        goal = Observation(1.0, {"tcp": np.array([*target, place_z])})
        for case in ("still", "moved"):
            perts = [Perturbation("obstacle", list(MOVE), MOVE_AT)] if case == "moved" else []
            rollout = _execute(predictor, "ur10-visual", goals=[goal], perturbations=perts, seed=1000 + seed)
            o = rollout.outcome
            wins[case] += bool(o["success"])
            far_side = bool(rollout.measured[-1, 1] < Visual.REGION_Y[1] + 0.05)
            crossed[case] += far_side and not o["touched"]
            rows.append(
                [
                    1000 + seed,
                    case,
                    o["success"],
                    f"{100 * o['placement_error_m']:.1f} cm",
                    o["touched"],
                    far_side,
                    o.get("failure", ""),
                ]
            )
            if seed == seeds[0]:
                shown[case] = rollout
    fig, ax = plt.subplots(figsize=(6, 6))
    for k, (u0, u1, v0, v1) in enumerate(Rooms.walls(rooms[seeds[0]])):
        corners = Visual.to_table(np.array([[u0, v0], [u1, v1]]))
        for moved, style in ((False, "-"), (True, ":")):
            shift = np.array(MOVE) if moved and k == 0 else np.zeros(2)
            (x0, y0), (x1, y1) = corners + shift
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "r" + style)
    for case, color in (("still", "tab:blue"), ("moved", "tab:green")):
        r = shown[case]
        ax.plot(r.measured[:, 0], r.measured[:, 1], color=color, label=f"executed, obstacle {case}")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    n = len(seeds)
    ctx.text(
        f"{n_train} demos (`cnmp record ur10-visual --n-demos {n_train} --arg "
        f"paths_per_scene={VISUAL_PATHS_PER_SCENE}`: two red obstacles per scene, a fixed top-down camera, "
        f"{VISUAL_PATHS_PER_SCENE} paths with other start and end points per scene). The thesis recorded "
        "500 demos, one per scene; with those the CNMP learned each training image's end point by heart and "
        "missed the end points of held-out demos by 8.8 cm on average even when given them; with 1500, one "
        "per scene, by 4.4 cm; with 1500 in scenes of 3, by 2.5 cm. The CNMP drives the simulated UR10 with "
        "`cnmp execute`. In each test scene "
        f"(seeds {', '.join(str(1000 + s) for s in seeds)}) it runs once with the obstacles still "
        "and once with the floor-side obstacle "
        f"moved by {MOVE} m at phase {MOVE_AT}: the camera image is re-rendered "
        "and the conditioning rebuilt. Each run is conditioned on the measured start and on the scene's "
        "place target at t = 1 (its x is drawn per scene, independently of the obstacles, so no image "
        "tells it). "
        "Success: the object placed within 3 cm of the target, upright, no obstacle touched. Crossed clear "
        "(the thesis's criterion): the gripper ends on the far side of the table, within 5 cm of the "
        "target's y, and no obstacle was touched.",
        "## Closed-loop success (Figure 7.6)",
    )
    ctx.table(
        ["seed", "obstacles", "success", "placement error", "touched", "crossed to the far side", "failure"],
        rows,
    )
    ctx.figure(fig, "figure_7_6.png", "Figure 7.6: executed gripper paths; dotted: the moved obstacle")
    ctx.results["success"] = {case: wins[case] / n for case in wins}
    ctx.results["crossed_clear"] = {case: crossed[case] / n for case in crossed}
    ctx.compare(
        "success (placed within 3 cm), obstacles still / moved mid-run",
        f"{wins['still']}/{n} / {wins['moved']}/{n}",
        "not reported",
        {"ProMP": "n/a (no image input)"},
    )
    ctx.compare(
        "crossed clear, obstacles still / moved mid-run",
        f"{crossed['still']}/{n} / {crossed['moved']}/{n}",
        "adapts in the shown runs",
        {"ProMP": "n/a (no image input)"},
    )


# --- §7.4 ---------------------------------------------------------------------------------------------------
@experiment(
    "ur10-pick-place",
    "§7.4",
    "§7.4 Task parameters: pick and place over a wall, inside and outside the demos",
)
def _pick_place(ctx: Context) -> None:
    plt = _plt()
    settings = list(THESIS_TABLE_7_1)
    demos = ctx.record("ur10-pick-place")
    truth = ctx.record(
        "ur10-pick-place",
        len(settings),
        0,
        task_args={"settings": [list(s) for s in settings]},
        file="ground-truth",
    )
    predictor = ctx.train(demos, _steps(ctx, 1500))
    channels = demos.sm_channels
    train_demos = demos.split("train")
    phases = [d.phase() for d in train_demos]
    paths = [d.sm(channels) for d in train_demos]
    params = np.stack([d.params for d in train_demos])
    gmr = GMRBaseline(phases, paths, params=params, n_components=1)
    n_joints = 6
    grid = np.linspace(0.0, 1.0, 100)  # the ProMP's EM is cubic in dims x basis: joints only, 30 steps
    promp = ProMPBaseline(
        [grid] * len(paths),
        [resample(p, y[:, :n_joints], grid) for p, y in zip(phases, paths, strict=True)],
        n_iter=30,
    )
    errs = {"CNMP": {}, "GMR": {}, "ProMP": {}}
    executed = {}
    run_settings = settings[:1] if ctx.quick else settings
    fig, axes = plt.subplots(3, n_joints, figsize=(18, 8))
    for d, setting in zip(truth.demos, settings, strict=True):
        gamma = np.array(setting, dtype=np.float32)
        phase, sm = d.phase(), d.sm(channels)
        start = Observation(0.0, {c.name: d.obs[c.name][0] for c in channels})
        cnmp_joints = predictor.predict([start], phase, params=gamma).channel("joints")[0]
        cond = [(0.0, sm[0], np.ones(sm.shape[1]))]
        gmr_joints = gmr.predict(cond, phase, params=gamma)[:, :n_joints]
        promp_joints = promp.predict([(0.0, sm[0, :n_joints], np.ones(n_joints))], phase)[0]
        truth_joints = d.obs["joints"]
        errs["CNMP"][setting] = joint_errors_deg(cnmp_joints, truth_joints)
        errs["GMR"][setting] = joint_errors_deg(gmr_joints, truth_joints)
        errs["ProMP"][setting] = joint_errors_deg(promp_joints, truth_joints)
        if setting in ((3, 3), (4, 7), (9, 11)):
            row = ((3, 3), (4, 7), (9, 11)).index(setting)
            for j in range(n_joints):
                ax = axes[row, j]
                for p, y in zip(phases, train_demos, strict=True):
                    ax.plot(p, np.degrees(y.obs["joints"][:, j]), color="0.75", lw=0.7)
                ax.plot(phase, np.degrees(truth_joints[:, j]), "b--", lw=1.2, label="ground truth")
                ax.plot(phase, np.degrees(cnmp_joints[:, j]), "r", lw=1.2, label="CNMP")
                ax.plot(phase, np.degrees(gmr_joints[:, j]), color="tab:green", lw=0.8, label="GMR")
                ax.set_title(f"{setting}: {JOINTS[j]}", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    axes[0, 0].set_ylabel("degrees")
    for setting in run_settings:
        gamma = np.array(setting, dtype=np.float32)
        executed[setting] = _execute(predictor, "ur10-pick-place", params=gamma).outcome
    ctx.text(
        "Trained on the thesis's 8 settings h_o in {2, 6} x h_w in {2, 4, 6, 8} "
        "(`cnmp record ur10-pick-place`); "
        "tested against the scripted expert's trajectories at the 6 test settings (recorded with "
        "`--arg settings=...`), every model conditioned on gamma = (h_o, h_w) and the start pose. Errors are "
        "mean absolute joint errors in degrees over the whole trajectory. GMR: one Gaussian over (gamma, "
        "trajectory), i.e. linear-Gaussian regression from gamma; ProMP cannot take gamma (start only).",
        "## Table 7.1: average joint errors (degrees)",
    )
    rows = []
    for setting in settings:
        kind = "interpolation" if setting in INTERPOLATION else "extrapolation"
        rows.append(
            [f"{setting} {kind}", "CNMP"]
            + [f"{e:.3f}" for e in errs["CNMP"][setting]]
            + [f"{max(errs['GMR'][setting]):.2f}", f"{max(errs['ProMP'][setting]):.2f}"]
        )
        rows.append(["", "thesis"] + [f"{e:.3f}" for e in THESIS_TABLE_7_1[setting]] + ["", ""])
    ctx.table(["(h_o, h_w)", "", *JOINTS, "GMR worst joint", "ProMP worst joint"], rows)
    ctx.figure(
        fig, "figure_7_9.png", "Figure 7.9: (3, 3), (4, 7), (9, 11); gray: the demos, blue: ground truth"
    )
    ctx.text("## Executed in the simulator (`cnmp execute`)")
    ctx.table(
        ["(h_o, h_w)", "success", "placement error", "upright", "wall touched", "halted", "failure"],
        [
            [
                s,
                o["success"],
                f"{100 * o['placement_error_m']:.1f} cm",
                o["upright"],
                o["touched"],
                f"{o['halt_time_s']:.1f} s",
                o.get("failure", ""),
            ]
            for s, o in executed.items()
        ],
    )
    ctx.results["joint_errors_deg"] = {m: {str(s): e for s, e in v.items()} for m, v in errs.items()}
    ctx.results["executed"] = {str(s): o for s, o in executed.items()}

    def worst(model: str) -> str:
        """The worst joint error in interpolation / in extrapolation."""
        inside = max(max(errs[model][s]) for s in INTERPOLATION)
        outside = max(max(errs[model][s]) for s in settings if s not in INTERPOLATION)
        return f"{inside:.2f}° / {outside:.1f}°"

    ctx.compare(
        "Table 7.1 worst joint error, interpolation / extrapolation",
        worst("CNMP"),
        "0.28° / 18.0°",
        {m: worst(m) for m in ("GMR", "ProMP")},
    )
    wins = sum(o["success"] for o in executed.values())
    ctx.compare(
        "executed successes at the test settings",
        f"{wins}/{len(executed)}",
        "5/6 (all up to (7, 9))",
    )


# --- §7.5 ---------------------------------------------------------------------------------------------------
@experiment(
    "ur10-containers",
    "§7.5",
    "§7.5 Containers: sorting by sensed shape and weight, and a mid-carry mass change",
)
def _containers(ctx: Context) -> None:
    from cnmp_cli.sim.tasks import Containers

    plt = _plt()
    demos = ctx.record("ur10-containers")
    predictor = ctx.train(demos, _steps(ctx, 1500))
    n = 2 if ctx.quick else 20
    wins, rows, examples = {False: 0, True: 0}, [], []
    for mass_change in (False, True):
        for seed in range(n):
            scene, perts = containers_scene(seed, mass_change)
            rollout = _execute(predictor, "ur10-containers", perturbations=perts, seed=seed, scene=scene)
            o = rollout.outcome
            wins[mass_change] += bool(o["success"])
            if mass_change:
                examples.append((scene, perts, rollout))
            rows.append(
                [
                    seed,
                    f"{scene['shape']} {scene['mass']:.2f} kg",
                    ", ".join(map(str, perts)) or "-",
                    o["success"],
                    f"{100 * o['placement_error_m']:.1f} cm",
                    o.get("failure", ""),
                ]
            )
    # Figure 7.13: the latest mass change that was handled (the light target first, then the heavy one)
    scene, perts, rollout = max(examples, key=lambda e: (e[2].outcome["success"], e[1][0].at))
    offsets = np.cumsum([0] + [c.dim for c in rollout.channels])
    k = [c.name for c in rollout.channels].index("tcp")
    final = rollout.predicted_final[:, offsets[k] : offsets[k] + 2]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    for (shape, category), xy in Containers.TARGETS.items():
        ax.plot(*xy, "s", ms=14, mfc="none", color="k")
        ax.annotate(f"{shape}\n{category}", xy, textcoords="offset points", xytext=(12, -8), fontsize=7)
    sc = ax.scatter(final[:, 0], final[:, 1], c=rollout.phase, s=6, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="phase")
    ax.set_title(f"predicted final position: {scene['shape']} {scene['mass']:.2f} kg, {perts[0]}", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    tick = np.arange(len(rollout.phase))
    ax2.plot(tick, final[:, 0], label="final x")
    ax2.plot(tick, final[:, 1], label="final y")
    if perts[0].applied_at_tick is not None:
        ax2.axvline(perts[0].applied_at_tick, color="k", ls=":", label="mass added")
    ax2.set_xlabel("control tick")
    ax2.set_ylabel("m")
    ax2.legend()
    ctx.text(
        f"{len(demos.split('train'))} demos (`cnmp record ur10-containers`: cube or cylinder, "
        "light or heavy, "
        "each sorted to its own target); the model is told neither, it senses them "
        "through the finger aperture "
        f"and the wrist F/T sensor. {n} test episodes without and {n} with a mass change: a light container "
        "gets the mass that makes it heavy at a random phase in [0.3, 0.7] "
        "and must then go to the heavy target.",
        "## Closed-loop success",
    )
    ctx.table(["seed", "container", "perturbation", "success", "placement error", "failure"], rows)
    ctx.figure(
        fig,
        "figure_7_13.png",
        "Figure 7.13: the predicted final position over the run (mass added mid-carry)",
    )
    ctx.results["success"] = {"without": wins[False] / n, "with_mass_change": wins[True] / n}
    ctx.compare(
        "success without / with mid-carry mass change",
        f"{wins[False]}/{n} / {wins[True]}/{n}",
        "placed at the heavy target in the shown run",
        {"ProMP": "n/a (no sensor conditioning in the loop)"},
    )


# --- §7.6 ---------------------------------------------------------------------------------------------------
SIGMAS_LW = (0.02, 0.05, 0.1, 0.2, 0.5, math.inf)


@experiment("tanh-blend", "§7.6", "§7.6 Blending primitives: CNMP against the locally weighted CNMP")
def _tanh_blend(ctx: Context) -> None:
    plt = _plt()
    demos = ctx.record("tanh-blend")
    plain = ctx.train(demos, ["model.sigma_lw=null", *_steps(ctx, 2000)], label="cnmp")
    local = ctx.train(demos, _steps(ctx, 2000), label="lw-cnmp")
    sigma = local.spec.config.sigma_lw
    conds = [Observation(0.0, {"y": np.array([1.0])}), Observation(1.0, {"y": np.array([1.0])})]
    t = np.linspace(0.0, 1.0, 200)
    train_demos = demos.split("train")
    promp = ProMPBaseline([d.phase() for d in train_demos], [d.sm(demos.sm_channels) for d in train_demos])
    means = {
        "CNMP": plain.predict(conds, t).mean[:, 0],
        f"LW-CNMP (sigma_lw {sigma})": local.predict(conds, t).mean[:, 0],
        "ProMP": promp.predict([(c.t, c.values["y"], np.ones(1)) for c in conds], t)[0][:, 0],
    }

    def errors(y: np.ndarray) -> tuple[float, float]:
        return abs(float(y[0]) - 1.0), abs(float(y[-1]) - 1.0)

    rows = [[m, f"{errors(y)[0]:.3f}", f"{errors(y)[1]:.3f}"] for m, y in means.items()]
    sweep = {s: local.predict(conds, t, sigma_lw=s).mean[:, 0] for s in SIGMAS_LW}
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    for d in train_demos:
        ax.plot(d.phase(), d.obs["y"][:, 0], color="0.7", lw=1)
        ax2.plot(d.phase(), d.obs["y"][:, 0], color="0.7", lw=1)
    for m, y in means.items():
        ax.plot(t, y, label=m)
    ax.plot([0, 1], [1, 1], "ko")
    ax.set_title("conditioned on (t=0, y=1) and (t=1, y=1)")
    ax.legend(fontsize=8)
    for s, y in sweep.items():
        ax2.plot(t, y, label=f"sigma_lw {s:g}")
    ax2.plot([0, 1], [1, 1], "ko")
    ax2.set_title("the LW-CNMP's sigma_lw at query time")
    ax2.legend(fontsize=8)
    ctx.text(
        "Two demos, y = tanh(4(2t - 1)) and y = -tanh(4(2t - 1)) (`cnmp record tanh-blend`); no demo passes "
        "through both (t=0, y=1) and (t=1, y=1). The plain CNMP averages the two representations; the "
        "locally weighted CNMP weights each by a Gaussian in time around the query (width sigma_lw) and so "
        "can switch from one primitive to the other. Errors: |predicted mean - 1| at t = 0 and t = 1.",
        "## Error at the two conditions (Figure 7.15)",
    )
    ctx.table(["model", "error at t=0", "error at t=1"], rows)
    ctx.text("## The effect of sigma_lw (the same LW-CNMP, width changed at query time)")
    ctx.table(
        ["sigma_lw", "error at t=0", "error at t=1", "y at t=0.5"],
        [
            [f"{s:g}", f"{errors(y)[0]:.3f}", f"{errors(y)[1]:.3f}", f"{y[len(t) // 2]:+.3f}"]
            for s, y in sweep.items()
        ],
    )
    ctx.figure(fig, "figure_7_15.png", "Figure 7.15: CNMP against LW-CNMP (left), sigma_lw (right)")
    ctx.results["errors"] = {m: errors(y) for m, y in means.items()}
    ctx.results["sigma_lw"] = {f"{s:g}": errors(y) for s, y in sweep.items()}
    worst = {m: max(errors(y)) for m, y in means.items()}
    lw_name = next(m for m in means if m.startswith("LW"))
    ctx.compare(
        "worst error at the two conditions, LW-CNMP",
        f"{worst[lw_name]:.3f}",
        "LW-CNMP meets both, CNMP does not (figure only)",
        {"plain CNMP": f"{worst['CNMP']:.3f}", "ProMP": f"{worst['ProMP']:.3f}"},
    )


# --- chapter 3 ----------------------------------------------------------------------------------------------
@experiment("lever-up", "ch. 3", "Chapter 3: shape contexts for lever-up support prediction")
def _lever_up(ctx: Context) -> None:
    from cnmp_cli.leverup import record_lever_up, write_report

    data = ctx.out / "data" / f"lever-up{'-quick' if ctx.quick else ''}.h5"
    if not data.exists():
        record_lever_up(data, n_shapes=40 if ctx.quick else 100, seed=ctx.seed)
    write_report(data, ctx.out, ctx.quick, ctx.seed)
    curve = json.loads((ctx.out / "results.json").read_text())["learning_curve"]
    last = max(r["fraction"] for r in curve)
    best = {(r["learner"], r["features"]): r["shape_acc"] for r in curve if r["fraction"] == last}
    ctx.compare(
        f"shape-level accuracy, MLP ShapeCon / ForcePose ({_pct(last)} training shapes)",
        f"{_pct(best[('MLP', 'ShapeCon')])} / {_pct(best[('MLP', 'ForcePose')])}",
        "90 % / 76 %",
        {"SVM": f"{_pct(best[('SVM', 'ShapeCon')])} / {_pct(best[('SVM', 'ForcePose')])}"},
    )
    # the chapter-3 report writes its own report.md and results.json; the summary rows join the latter
    results = json.loads((ctx.out / "results.json").read_text())
    (ctx.out / "results.json").write_text(json.dumps({**results, "summary": ctx.summary}, indent=1))
    ctx.own_report = True


# --- all of it ----------------------------------------------------------------------------------------------
def reproduce(
    names: list[str], out: str | Path = "reports", quick: bool = False, seed: int = 0, log=print
) -> Path:
    """Run the experiments ``names`` (``["all"]``: every one) and write their reports and the summary."""
    names = list(EXPERIMENTS) if names in (["all"], []) else names
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise CnmpError(f"unknown experiment {unknown[0]!r}, expected all or one of {', '.join(EXPERIMENTS)}")
    out = Path(out)
    summary_path = out / "summary.json"
    try:  # the experiments reproduced into ``out`` before, kept in the summary
        done = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    except json.JSONDecodeError as exc:
        raise CnmpError(
            f"{summary_path}: not a summary written by cnmp reproduce ({exc}); delete it"
        ) from exc
    for name in names:
        exp = EXPERIMENTS[name]
        ctx = Context(name, exp.title, out, quick, seed, log)
        log(f"{exp.section} {name}: {exp.title}")
        t0 = time.perf_counter()
        exp.run(ctx)
        seconds = time.perf_counter() - t0
        if not ctx.own_report:
            ctx.write(seconds)
        done[name] = {"section": exp.section, "rows": ctx.summary, "seconds": seconds, "quick": quick}
        summary_path.write_text(json.dumps(done, indent=1))  # after each: an interruption keeps them
        write_summary(done, out)
        log(f"  wrote {ctx.out / 'report.md'} ({seconds:.0f} s)")
    return out / "README.md"


def write_summary(experiments: dict, out: Path) -> Path:
    """``OUT/README.md``: one table across every experiment reproduced so far in ``out``."""
    columns = ["ProMP", "DMP", "GMR", "plain CNMP", "SVM"]
    lines = [
        "# cnmp reproduce: the thesis's experiments",
        "",
        "| experiment | metric | this tool | thesis | " + " | ".join(columns) + " | run time |",
        "| --- | --- | --- | --- | " + " | ".join("---" for _ in columns) + " | --- |",
    ]
    order = [n for n in EXPERIMENTS if n in experiments]
    for name in order:
        exp = experiments[name]
        when = f"{exp['seconds']:.0f} s" + (" (quick)" if exp["quick"] else "")
        for row in exp["rows"]:
            cells = [row.get(c, "") for c in columns]
            lines.append(
                f"| [{exp['section']} {name}]({name}/report.md) | {row['metric']} | {row['cnmp']} | "
                f"{row['thesis']} | " + " | ".join(cells) + f" | {when} |"
            )
    path = out / "README.md"
    path.write_text("\n".join(lines) + "\n")
    return path
