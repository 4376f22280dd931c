"""``execute``: the CNMP closes the control loop on the simulated UR10 (thesis §6.3).

Each control tick the CNMP is conditioned on the external goals plus the measured SM at the current phase
t_c, queried at t_c, t_c + dt and 1; the motor dims of the prediction at t_c + dt become the PD setpoint.
When the prediction at t_c and the measurement disagree by more than a threshold (normalized units, per
channel) the phase stops advancing until they agree again; a halt longer than ``max_halt_s`` ends the run
as a failure. Perturbations are injected at given phases.
"""

from __future__ import annotations

import json
import math
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import h5py
import numpy as np

from cnmp_cli.data.format import offsets
from cnmp_cli.errors import CnmpError
from cnmp_cli.outputs import ROLLOUT, check_output, claim
from cnmp_cli.parallel import ordered
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.sim.env import Perturbation
from cnmp_cli.sim.expert import CONTROL_HZ
from cnmp_cli.tasks import close_open_tasks, get_task, open_task, task_names

PERTURB_GRAMMAR = (
    "mass:+KG@PHASE | push:[FX,FY,FZ]@PHASE:SECONDS | obstacle:[DX,DY]@PHASE | joint:[D1,...,D6]@PHASE "
    "(e.g. mass:+1.5@0.45, push:[0,40,0]@0.3:0.1; phases in [0, 1], metres, newtons, radians; "
    "PHASE may be lift or lift+DPHASE: after the object leaves the table, e.g. mass:+1.5@lift+0.05)"
)
_SPEC = re.compile(r"^(mass|push|obstacle|joint):(.+?)@(lift(?:\+[0-9.eE]+)?|[-+0-9.eE]+)(?::([0-9.eE]+))?$")
_DIMS = {"mass": 1, "push": 3, "obstacle": 2, "joint": 6}


def parse_perturbation(text: str) -> Perturbation:
    """``"mass:+1.5@0.45"`` -> Perturbation; a CnmpError with the grammar otherwise."""
    match = _SPEC.match(text.strip())
    if not match:
        raise CnmpError(f"--perturb {text}: not a perturbation; expected {PERTURB_GRAMMAR}")
    kind, raw, at, duration = match.groups()
    body = raw.strip()
    if body.startswith("[") != body.endswith("]"):
        raise CnmpError(f"--perturb {text}: unbalanced brackets; expected {PERTURB_GRAMMAR}")
    after_lift = at.startswith("lift")
    try:
        value = [float(v) for v in body.strip("[]").split(",") if v.strip()]
        phase = float(at[len("lift+") :] or 0.0) if after_lift else float(at)
        seconds = float(duration) if duration else 0.0
    except ValueError as exc:
        raise CnmpError(f"--perturb {text}: {exc}; expected {PERTURB_GRAMMAR}") from exc
    if len(value) != _DIMS[kind] or not np.all(np.isfinite(value)):
        raise CnmpError(
            f"--perturb {text}: {kind} takes {_DIMS[kind]} finite value(s); expected {PERTURB_GRAMMAR}"
        )
    if not 0.0 <= phase <= 1.0:
        raise CnmpError(f"--perturb {text}: phase {phase} is outside [0, 1]")
    if kind == "push" and seconds <= 0:
        raise CnmpError(f"--perturb {text}: a push needs a duration, e.g. push:[0,40,0]@0.3:0.1")
    if kind != "push" and duration:
        raise CnmpError(f"--perturb {text}: only push takes a duration")
    return Perturbation(kind, value, phase, seconds, after_lift=after_lift)


@dataclass
class LoopPolicy:
    """How the loop conditions and halts.

    Time halting: thresholds on |prediction - measurement| / std (the data's std of each dim), for motor
    and sensor channels or per channel by name, and the longest halt before the run counts as failed.
    By default only the motor channels halt time: the sensors condition the plan, the arm must follow it.
    Sensor memory: besides the current reading, the last ``sensor_memory`` readings taken every
    ``sensor_memory_s`` seconds of phase stay in the conditioning set, so that what the sensors told
    (the weight that was carried) is not forgotten when they stop telling it (after the release)."""

    motor: float = 0.3
    sensor: float = math.inf
    per_channel: dict[str, float] = field(default_factory=dict)
    max_halt_s: float = 4.0
    timeout_s: float = 600.0  # wall-clock bound on one run, whatever the halts
    sensor_smoothing_s: float = 0.1  # time constant of the low-pass on sensor channels used for conditioning
    sensor_median_ticks: int = 5  # a median over this many ticks before the low-pass drops contact spikes
    sensor_memory: int = 3
    sensor_memory_s: float = 0.5

    @classmethod
    def with_thresholds(cls, items: list[str], **settings) -> LoopPolicy:
        """A policy halting at ``motor=X``, ``sensor=X`` or ``CHANNEL=X`` (X >= 0, normalized units)."""
        policy = cls(**settings)
        for item in items:
            key, _, value = item.partition("=")
            try:
                number = float(value)
            except ValueError:
                raise CnmpError(f"--halt-threshold {item}: expected NAME=NUMBER") from None
            if not number >= 0:
                raise CnmpError(f"--halt-threshold {item}: expected a threshold >= 0 (normalized units)")
            if key in ("motor", "sensor"):
                setattr(policy, key, number)
            else:
                policy.per_channel[key] = number
        return policy


@dataclass
class Rollout:
    """What one closed-loop run did, tick by tick, and how it ended."""

    task: str
    phase: np.ndarray  # (N,) phase at each tick
    measured: np.ndarray  # (N, D) SM as sensed
    predicted: np.ndarray  # (N, D) mean at the tick's phase + dt (the setpoint's source)
    predicted_std: np.ndarray  # (N, D)
    predicted_final: np.ndarray  # (N, D) mean at phase 1, as estimated at each tick
    halted: np.ndarray  # (N,) bool
    perturbations: list[Perturbation]
    outcome: dict
    channels: list = field(default_factory=list)
    scene: dict = field(default_factory=dict)  # the scene the episode ran in

    def summary_rows(self) -> list[tuple[str, str]]:
        """(measure, value) pairs of how the run ended, as ``cnmp execute`` prints them."""
        o = self.outcome
        rows = [
            ("success", str(o["success"])),
            ("final placement error", f"{o['placement_error_m'] * 100:.1f} cm"),
            ("tracking error (motor dims, normalized)", f"{o['tracking_error']:.3f}"),
            ("total halt time", f"{o['halt_time_s']:.2f} s"),
            ("control rate", f"{o['control_rate_hz']:.0f} ticks/s"),
            ("ticks", str(o["ticks"])),
            ("perturbations", ", ".join(map(str, self.perturbations)) or "none"),
        ]
        keys = ("shape", "mass", "touched", "failure")
        return rows + [(k, str(v)) for k, v in o.items() if k in keys and v != ""]

    def save(self, path: str | Path, force: bool = False) -> Path:
        path = Path(path)
        check_output(path, (".h5", ".hdf5"), "--out")
        claim(path, ROLLOUT, force, remove=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(path, "w") as f:
            f.attrs["format"] = ROLLOUT
            g = f.create_group("rollout")
            for name in ("phase", "measured", "predicted", "predicted_std", "predicted_final", "halted"):
                g[name] = getattr(self, name)
            g.attrs["task"] = self.task
            g.attrs["channels"] = json.dumps([c.to_json() for c in self.channels])
            g.attrs["perturbations"] = json.dumps([asdict(pert) for pert in self.perturbations])
            g.attrs["outcome"] = json.dumps(self.outcome)
            g.attrs["scene"] = json.dumps(self.scene)
        return path


@dataclass
class Episode:
    """One closed-loop run to make: the scene (a whole scene, or some ``--arg`` keys with the rest drawn
    from ``seed``), external goals, gamma (P,) and perturbations."""

    scene: dict = field(default_factory=dict)
    seed: int = 0
    goals: list[Observation] = field(default_factory=list)
    params: np.ndarray | None = None
    perturbations: list[Perturbation] = field(default_factory=list)


def robot_task(task_name: str | None, predictor: Predictor):
    """The simulated task ``task_name`` (default: the run's), checked against the run's channels."""
    spec = predictor.spec
    task_name = task_name or spec.task
    if task_name not in task_names(simulated=True):
        raise CnmpError(
            f"--task {task_name}: not a simulated task; execute runs "
            f"{', '.join(task_names(simulated=True))} (a model of imported data can only predict)"
        )
    if spec.task and spec.task != task_name:
        raise CnmpError(f"--task {task_name}: the run was trained on {spec.task!r}")
    task = get_task(task_name)
    task_channels = {(c.name, c.dim) for c in task.channels}
    missing = [c.name for c in spec.sm_channels if (c.name, c.dim) not in task_channels]
    if missing:
        raise CnmpError(
            f"{predictor.run_dir}: channel {missing[0]!r} is not what task {task_name} measures now "
            f"({', '.join(c.name for c in task.channels)}); record its demos afresh and retrain"
        )
    return task


def _check_policy(predictor: Predictor, halt: LoopPolicy, condition_on: str) -> None:
    unknown = set(halt.per_channel) - {c.name for c in predictor.spec.sm_channels}
    if unknown:
        raise CnmpError(
            f"--halt-threshold: unknown channel {sorted(unknown)[0]!r}, expected one of "
            f"{', '.join(c.name for c in predictor.spec.sm_channels)}"
        )
    if condition_on not in ("sensors", "all"):
        raise CnmpError(f"--condition-on {condition_on}: expected sensors or all")
    if not 0 < halt.timeout_s < math.inf:
        raise CnmpError(f"--timeout {halt.timeout_s:g}: expected a number of seconds > 0")
    if not 0 <= halt.max_halt_s <= halt.timeout_s:
        raise CnmpError(
            f"--max-halt {halt.max_halt_s:g}: expected seconds in [0, --timeout {halt.timeout_s:g}]"
        )


JOINT_KNOCK_MAX = math.pi / 2  # rad: a joint perturbation beyond this is not a knock


def _check_perturbations(task, env, perturbations: list[Perturbation]) -> None:
    """What the built scene cannot take: a mass change that leaves the object with no mass, a knock
    beyond JOINT_KNOCK_MAX, an obstacle move where nothing can be moved."""
    for pert in perturbations:
        if pert.kind == "mass" and env.layout.obj.mass + pert.value[0] <= 0:
            raise CnmpError(
                f"--perturb {pert}: the object weighs {env.layout.obj.mass:g} kg, expected a change above "
                f"{-env.layout.obj.mass:g}"
            )
        if pert.kind == "joint" and max(abs(v) for v in pert.value) > JOINT_KNOCK_MAX:
            raise CnmpError(f"--perturb {pert}: expected joint offsets within ±{JOINT_KNOCK_MAX:.2f} rad")
        if pert.kind == "obstacle" and not env.layout.movable:
            raise CnmpError(f"--perturb {pert}: task {task.name} has no obstacle to move")


def execute(
    run: str | Path | None,
    task_name: str | None = None,
    goals: list[Observation] | None = None,
    params: np.ndarray | None = None,
    perturbations: list[Perturbation] | None = None,
    seed: int = 0,
    scene: dict | None = None,
    halt: LoopPolicy | None = None,
    render: str | Path | None = None,
    predictor: Predictor | None = None,
    condition_on: str = "sensors",
) -> Rollout:
    """Run the CNMP-driven control loop of a trained run on ``task_name`` (default: the run's task) and
    return the rollout.

    ``goals`` are external conditions, ``params`` gamma (P,), ``scene`` the scene or some of its keys
    (e.g. ``{"shape": "cube", "mass": 0.5}``; the rest is drawn from ``seed``). Each tick conditions on the
    goals, the SM measured at the start, and the SM measured now: its sensor channels
    (``condition_on="sensors"``, so that the predicted motor values at t_c are the plan, and their gap to
    the measured ones is a real tracking error), or every channel (``"all"``, the literal §6.3 loop, which
    follows any drift). A NaN or a sigma blow-up stops the arm, and the rollout so far is attached to the
    CnmpError raised (``exc.rollout``).
    """
    if seed < 0:
        raise CnmpError(f"--seed {seed}: expected a seed >= 0")
    predictor = predictor or Predictor.load(run)
    halt = halt or LoopPolicy()
    _check_policy(predictor, halt, condition_on)
    task = robot_task(task_name, predictor)
    episode = Episode(dict(scene or {}), seed, list(goals or []), params, list(perturbations or []))
    try:
        if render is not None:
            task.env.start_capture()
        return run_episode(task, predictor, episode, halt, condition_on)
    finally:
        if render is not None and task.env.frames:
            task.env.save_capture(render)
        task.close()


def evaluate(
    predictor: Predictor,
    task_name: str | None,
    episodes: list[Episode],
    halt: LoopPolicy | None = None,
    condition_on: str = "sensors",
    jobs: int = 1,
    backend: str = "loky",
) -> list[Rollout]:
    """Run every episode with one policy: a rollout each, in the order of ``episodes``. ``jobs`` > 1 runs
    them in worker processes (``cnmp_cli.parallel``), each worker with its own simulated world. A run the
    model stopped (NaN, sigma blow-up) counts as a failure with its rollout so far
    (``outcome["failure"]``)."""
    halt = halt or LoopPolicy()
    _check_policy(predictor, halt, condition_on)
    task_name = robot_task(task_name, predictor).name
    runs = [EpisodeJob(predictor, task_name, episode, halt, condition_on) for episode in episodes]
    try:
        return list(ordered(run_episode_job, runs, jobs, backend))
    finally:
        close_open_tasks()


@dataclass
class EpisodeJob:
    """One episode to run with a policy (what ``evaluate`` hands a worker)."""

    predictor: Predictor
    task: str
    episode: Episode
    halt: LoopPolicy
    condition_on: str


def run_episode_job(job: EpisodeJob) -> Rollout:
    """``run_episode`` in this process's world of the task; a run the model stopped is its rollout so far,
    marked with the failure."""
    task = open_task(job.task)
    try:
        return run_episode(task, job.predictor, job.episode, job.halt, job.condition_on)
    except CnmpError as exc:
        if getattr(exc, "rollout", None) is None:  # refused before the arm moved: the user's error
            raise
        exc.rollout.outcome["failure"] = str(exc)
        return exc.rollout


def run_episode(task, predictor: Predictor, episode: Episode, halt: LoopPolicy, condition_on: str) -> Rollout:
    """One closed-loop run of ``episode`` in ``task``'s environment."""
    spec = predictor.spec
    env = task.env
    scene = task.episode_scene(np.random.default_rng(episode.seed), episode.params, episode.scene)
    start_map = env.reset(scene, settle=True)
    _check_perturbations(task, env, episode.perturbations)
    params = episode.params if episode.params is not None else env.layout.params
    current = [c.name for c in spec.sm_channels if condition_on == "all" or c.role == "sensor"]
    goals = list(episode.goals) + [
        Observation(0.0, {c.name: np.asarray(start_map[c.name]) for c in spec.sm_channels})
    ]
    perturbations = episode.perturbations
    offsets = spec.offsets
    thresholds = np.concatenate(
        [np.full(c.dim, halt.per_channel.get(c.name, getattr(halt, c.role))) for c in spec.sm_channels]
    )
    limits = task.ACTUATOR_LIMITS  # channel -> (low, high) the actuator can reach
    low, high = np.concatenate(
        [np.repeat([limits.get(c.name, (-np.inf, np.inf))], c.dim, axis=0) for c in spec.sm_channels]
    ).T
    dt = 1.0 / (spec.duration_s * CONTROL_HZ)
    max_ticks = int((spec.duration_s + halt.max_halt_s) * CONTROL_HZ * 2) + 10
    rows: dict[str, list] = {
        k: [] for k in ("phase", "measured", "predicted", "predicted_std", "predicted_final", "halted")
    }
    phase, halted_s, failure, tick, model_failed = 0.0, 0.0, "", 0, False
    start = time.perf_counter()
    sensors = SensorFilter(spec, halt.sensor_smoothing_s, halt.sensor_median_ticks)
    memory: list[tuple[Observation, int]] = []  # (reading, handle in the conditioning)
    memory_dt = halt.sensor_memory_s / spec.duration_s
    live, live_image = None, None
    lift_phase = None  # the phase at which the object left the table, once it has

    def split(vector: np.ndarray) -> dict[str, np.ndarray]:
        return {c.name: vector[offsets[k] : offsets[k + 1]] for k, c in enumerate(spec.sm_channels)}

    while phase < 1.0 and tick < max_ticks:
        if time.perf_counter() - start > halt.timeout_s:
            failure = f"ran past the wall-clock limit of {halt.timeout_s:g} s at phase {phase:.3f}"
            break
        if lift_phase is None and env.lifted():
            lift_phase = phase
        for pert in perturbations:
            origin = lift_phase if pert.after_lift else 0.0  # None until the object has left the table
            if pert.applied_at_tick is None and origin is not None and phase >= origin + pert.at:
                pert.applied_at_tick, pert.applied_at_phase = tick, phase
                env.perturb(pert)
        measured_map = env.observe()
        measured = np.concatenate([np.asarray(measured_map[c.name], dtype=float) for c in spec.sm_channels])
        smoothed = sensors(measured_map)
        now = [Observation(phase, {n: smoothed.get(n, measured_map[n]) for n in current})] if current else []
        try:
            if live is None or env.image is not live_image:  # the first tick, or a new camera image
                live, live_image = predictor.condition(goals, params, env.image), env.image
                memory = [(obs, live.add(obs)) for obs, _ in memory]
            pred = live.predict(np.array([phase, min(phase + dt, 1.0), 1.0]), now[0] if now else None)
        except CnmpError as exc:
            failure, model_failed = f"the model failed at phase {phase:.3f}: {exc}", True
            break
        if np.any(pred.std > 50 * spec.norm.sm_std):
            failure, model_failed = f"sigma blew up at phase {phase:.3f}", True
            break
        planned = np.clip(pred.mean[0], low, high)  # a closure below 0 is met by an open hand
        error = np.abs(planned - measured) / spec.norm.sm_std
        halted = bool(np.any(error > thresholds))
        env.act(split(pred.mean[0] if halted else pred.mean[1]))
        for key, value in (
            ("phase", phase),
            ("measured", measured),
            ("predicted", pred.mean[1]),
            ("predicted_std", pred.std[1]),
            ("predicted_final", pred.mean[2]),
            ("halted", halted),
        ):
            rows[key].append(value)
        tick += 1
        if halted:
            halted_s += 1.0 / CONTROL_HZ
            if halted_s > halt.max_halt_s:
                failure = f"halted for more than {halt.max_halt_s:g} s at phase {phase:.3f}"
                break
        else:
            phase = min(phase + dt, 1.0)
        if now and halt.sensor_memory and (not memory or now[0].t - memory[-1][0].t >= memory_dt - 1e-9):
            memory.append((now[0], live.add(now[0])))
            if len(memory) > halt.sensor_memory:
                live.remove(memory.pop(0)[1])
    wall = time.perf_counter() - start
    if failure:
        env.stop_arm()
    else:
        env.hold(0.5)  # let the object settle
    outcome = env.outcome()
    motor_dims = np.concatenate(
        [np.arange(offsets[k], offsets[k + 1]) for k, c in enumerate(spec.sm_channels) if c.role == "motor"]
    )
    if failure:
        outcome["success"] = False
    pred_rows = np.asarray(rows["predicted"]) if rows["predicted"] else np.zeros((0, len(thresholds)))
    measured_rows = np.asarray(rows["measured"]) if rows["measured"] else np.zeros((0, len(thresholds)))
    outcome.update(
        {
            "failure": failure,
            "ticks": tick,
            "halt_time_s": halted_s,
            "tracking_error": float(
                np.mean((np.abs(pred_rows[:-1] - measured_rows[1:]) / spec.norm.sm_std)[:, motor_dims])
            )
            if tick > 1
            else float("nan"),
            "control_rate_hz": tick / wall if wall > 0 else 0.0,
            "final_phase": phase,
            "lift_phase": lift_phase,
            **{k: v for k, v in scene.items() if not isinstance(v, list)},
        }
    )
    rollout = Rollout(
        task.name,
        np.asarray(rows["phase"]),
        measured_rows,
        pred_rows,
        np.asarray(rows["predicted_std"]).reshape(pred_rows.shape),
        np.asarray(rows["predicted_final"]).reshape(pred_rows.shape),
        np.asarray(rows["halted"], dtype=bool),
        perturbations,
        outcome,
        list(spec.sm_channels),
        scene,
    )
    if model_failed:
        error = CnmpError(failure + "; the arm was stopped")
        error.rollout = rollout  # type: ignore[attr-defined]
        raise error
    return rollout


class SensorFilter:
    """The sensor channels as the loop conditions on them: clipped to the range the training demos
    covered (a reading never seen in training carries no information the model can use), the median of
    the last ``median_ticks`` readings (a contact spike of a tick or two is dropped, not averaged in), then
    low-passed with time constant ``tau_s`` (so that a jerk of the arm does not read as a new load)."""

    def __init__(self, spec, tau_s: float, median_ticks: int = 5) -> None:
        self.spec = spec
        self.alpha = 1.0 - math.exp(-1.0 / (CONTROL_HZ * tau_s)) if tau_s > 0 else 1.0
        self.median_ticks = max(1, median_ticks)
        self.offsets = offsets(spec.sm_channels)
        self.recent: dict[str, list[np.ndarray]] = {}
        self.state: dict[str, np.ndarray] = {}

    def __call__(self, measured: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One tick: measured (name -> (dim,)) -> the filtered sensor channels (name -> (dim,))."""
        for k, c in enumerate(self.spec.sm_channels):
            if c.role != "sensor":
                continue
            value = np.asarray(measured[c.name], dtype=float)
            if self.spec.sm_range is not None:
                sl = slice(self.offsets[k], self.offsets[k + 1])
                value = np.clip(value, self.spec.sm_range[0, sl], self.spec.sm_range[1, sl])
            recent = (self.recent.get(c.name, []) + [value])[-self.median_ticks :]
            self.recent[c.name] = recent
            value = np.median(recent, axis=0)
            previous = self.state.get(c.name)
            self.state[c.name] = value if previous is None else previous + self.alpha * (value - previous)
        return dict(self.state)
