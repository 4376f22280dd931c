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

from cnmp_cli.data.tasks import get_task
from cnmp_cli.errors import CnmpError
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.sim import pybullet as p
from cnmp_cli.sim.expert import CONTROL_HZ, SUBSTEPS

PERTURB_GRAMMAR = (
    "mass:+KG@PHASE | push:[FX,FY,FZ]@PHASE:SECONDS | obstacle:[DX,DY]@PHASE | joint:[D1,...,D6]@PHASE "
    "(e.g. mass:+1.5@0.45, push:[0,40,0]@0.3:0.1; phases in [0, 1], metres, newtons, radians)"
)
_SPEC = re.compile(r"^(mass|push|obstacle|joint):(.+?)@([-+0-9.eE]+)(?::([0-9.eE]+))?$")
_DIMS = {"mass": 1, "push": 3, "obstacle": 2, "joint": 6}


@dataclass
class Perturbation:
    """An event at phase ``at``: ``kind`` with ``value`` (kg; N; m; rad) lasting ``duration_s`` (push)."""

    kind: str
    value: list[float]
    at: float
    duration_s: float = 0.0
    applied_at_tick: int | None = None

    def __str__(self) -> str:
        value = (
            f"{self.value[0]:+g}"
            if self.kind == "mass"
            else "[" + ",".join(f"{v:g}" for v in self.value) + "]"
        )
        tail = f":{self.duration_s:g}" if self.kind == "push" else ""
        return f"{self.kind}:{value}@{self.at:g}{tail}"


def parse_perturbation(text: str) -> Perturbation:
    """``"mass:+1.5@0.45"`` -> Perturbation; a CnmpError with the grammar otherwise."""
    match = _SPEC.match(text.strip())
    if not match:
        raise CnmpError(f"--perturb {text}: not a perturbation; expected {PERTURB_GRAMMAR}")
    kind, raw, at, duration = match.groups()
    body = raw.strip()
    if body.startswith("[") != body.endswith("]"):
        raise CnmpError(f"--perturb {text}: unbalanced brackets; expected {PERTURB_GRAMMAR}")
    try:
        value = [float(v) for v in body.strip("[]").split(",") if v.strip()]
        phase = float(at)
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
    return Perturbation(kind, value, phase, seconds)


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
    sensor_smoothing_s: float = 0.1  # time constant of the low-pass on sensor channels used for conditioning
    sensor_median_ticks: int = 5  # a median over this many ticks before the low-pass drops contact spikes
    sensor_memory: int = 3
    sensor_memory_s: float = 0.5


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

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(path, "w") as f:
            g = f.create_group("rollout")
            for name in ("phase", "measured", "predicted", "predicted_std", "predicted_final", "halted"):
                g[name] = getattr(self, name)
            g.attrs["task"] = self.task
            g.attrs["channels"] = json.dumps([c.to_json() for c in self.channels])
            g.attrs["perturbations"] = json.dumps([asdict(pert) for pert in self.perturbations])
            g.attrs["outcome"] = json.dumps(self.outcome)
        return path


def execute(
    run: str | Path,
    task_name: str,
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
    """Run the CNMP-driven control loop of a trained run on ``task_name`` and return the rollout.

    ``goals`` are external conditions, ``params`` gamma (P,), ``scene`` task-specific scene arguments
    (e.g. ``{"shape": "cube", "mass": 0.5}``). Each tick conditions on the goals, the SM measured at the
    start, and the SM measured now: its sensor channels (``condition_on="sensors"``, so that the predicted
    motor values at t_c are the plan, and their gap to the measured ones is a real tracking error), or every
    channel (``"all"``, the literal §6.3 loop, which follows any drift). A NaN or a sigma blow-up stops the
    arm, and the rollout so far is attached to the CnmpError raised (``exc.rollout``).
    """
    predictor = predictor or Predictor.load(run)
    spec = predictor.spec
    task = get_task(task_name)
    if not hasattr(task, "start_episode"):
        raise CnmpError(f"--task {task_name}: not a simulated task; execute runs ur10-* tasks")
    if spec.task and spec.task != task_name:
        raise CnmpError(f"--task {task_name}: the run was trained on {spec.task!r}")
    task_channels = {(c.name, c.dim) for c in task.channels}
    missing = [c.name for c in spec.sm_channels if (c.name, c.dim) not in task_channels]
    if missing:
        raise CnmpError(
            f"{predictor.run_dir}: channel {missing[0]!r} is not what task {task_name} measures now "
            f"({', '.join(c.name for c in task.channels)}); record its demos afresh and retrain"
        )
    halt = halt or LoopPolicy()
    unknown = set(halt.per_channel) - {c.name for c in spec.sm_channels}
    if unknown:
        raise CnmpError(
            f"--halt-threshold: unknown channel {sorted(unknown)[0]!r}, expected one of "
            f"{', '.join(c.name for c in spec.sm_channels)}"
        )
    if condition_on not in ("sensors", "all"):
        raise CnmpError(f"--condition-on {condition_on}: expected sensors or all")
    perturbations = list(perturbations or [])
    goals = list(goals or [])
    try:
        episode = task.start_episode(np.random.default_rng(seed), params, dict(scene or {}))
        if params is None and episode.params is not None:
            params = episode.params
        if render is not None:
            task.start_render()
        return _loop(task, predictor, episode, goals, params, perturbations, halt, condition_on)
    finally:
        if render is not None and getattr(task, "frames", None):
            task.save_render(Path(render))
        task.close()


def _loop(
    task, predictor: Predictor, episode, goals, params, perturbations, halt: LoopPolicy, condition_on: str
) -> Rollout:
    spec = predictor.spec
    current = [c.name for c in spec.sm_channels if condition_on == "all" or c.role == "sensor"]
    start_map = task.measure(episode)
    goals = goals + [Observation(0.0, {c.name: np.asarray(start_map[c.name]) for c in spec.sm_channels})]
    world = task.world
    offsets = np.cumsum([0] + [c.dim for c in spec.sm_channels])
    thresholds = np.concatenate(
        [np.full(c.dim, halt.per_channel.get(c.name, getattr(halt, c.role))) for c in spec.sm_channels]
    )
    limits = getattr(task, "ACTUATOR_LIMITS", {})  # channel -> (low, high) the actuator can reach
    low, high = np.concatenate(
        [np.repeat([limits.get(c.name, (-np.inf, np.inf))], c.dim, axis=0) for c in spec.sm_channels]
    ).T
    dt = 1.0 / (spec.duration_s * CONTROL_HZ)
    max_ticks = int((spec.duration_s + halt.max_halt_s) * CONTROL_HZ * 2) + 10
    rows: dict[str, list] = {
        k: [] for k in ("phase", "measured", "predicted", "predicted_std", "predicted_final", "halted")
    }
    phase, halted_s, failure, tick, model_failed = 0.0, 0.0, "", 0, False
    push_until, push_force = -1, np.zeros(3)
    start = time.perf_counter()
    touched = False
    sensors = SensorFilter(spec, halt.sensor_smoothing_s, halt.sensor_median_ticks)
    memory: list[tuple[Observation, int]] = []  # (reading, handle in the conditioning)
    memory_dt = halt.sensor_memory_s / spec.duration_s
    live, live_image = None, None

    def split(vector: np.ndarray) -> dict[str, np.ndarray]:
        return {c.name: vector[offsets[k] : offsets[k + 1]] for k, c in enumerate(spec.sm_channels)}

    while phase < 1.0 and tick < max_ticks:
        for pert in perturbations:
            if pert.applied_at_tick is None and phase >= pert.at:
                pert.applied_at_tick = tick
                push_until, push_force = _apply(task, episode, pert, tick, push_until, push_force)
        measured_map = task.measure(episode)
        measured = np.concatenate([np.asarray(measured_map[c.name], dtype=float) for c in spec.sm_channels])
        smoothed = sensors(measured_map)
        now = [Observation(phase, {n: smoothed.get(n, measured_map[n]) for n in current})] if current else []
        try:
            if live is None or episode.image is not live_image:  # the first tick, or a new camera image
                live, live_image = predictor.condition(goals, params, episode.image), episode.image
                memory = [(obs, live.add(obs)) for obs, _ in memory]
            pred = live.predict(np.array([phase, min(phase + dt, 1.0), 1.0]), now[0] if now else None)
        except CnmpError as exc:
            failure, model_failed = f"the model failed at phase {phase:.3f}: {exc}", True
            break
        if np.any(pred.std > 50 * spec.sm_std):
            failure, model_failed = f"sigma blew up at phase {phase:.3f}", True
            break
        planned = np.clip(pred.mean[0], low, high)  # a closure below 0 is met by an open hand
        error = np.abs(planned - measured) / spec.sm_std
        halted = bool(np.any(error > thresholds))
        target = split(pred.mean[0] if halted else pred.mean[1])
        q_target = task.arm_target(target)
        q_from = world.q_command.copy()
        for sub in range(1, SUBSTEPS + 1):
            if tick < push_until:
                p.applyExternalForce(
                    world.robot,
                    world.tcp_link,
                    push_force.tolist(),
                    world.tcp_pose()[0].tolist(),
                    p.WORLD_FRAME,
                    physicsClientId=world.client,
                )
            task.drive(
                episode, target, q_from + (q_target - q_from) * sub / SUBSTEPS
            )  # no jerk within a tick
        touched = touched or any(world.hand_touches(b.id) for b in episode.watch)
        for key, value in (
            ("phase", phase),
            ("measured", measured),
            ("predicted", pred.mean[1]),
            ("predicted_std", pred.std[1]),
            ("predicted_final", pred.mean[2]),
            ("halted", halted),
        ):
            rows[key].append(value)
        if getattr(task, "frames", None) is not None:
            task.capture_frame(world, tick)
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
        world.command(world.joint_positions())  # stop the arm where it is
        world.step(SUBSTEPS)
    else:
        for _ in range(int(0.5 * CONTROL_HZ) * SUBSTEPS):  # let the object settle
            world.step()
    outcome = task.outcome(episode, touched)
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
                np.mean((np.abs(pred_rows[:-1] - measured_rows[1:]) / spec.sm_std)[:, motor_dims])
            )
            if tick > 1
            else float("nan"),
            "control_rate_hz": tick / wall if wall > 0 else 0.0,
            "final_phase": phase,
            **{k: v for k, v in episode.settings.items() if k != "room"},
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
        self.offsets = np.cumsum([0] + [c.dim for c in spec.sm_channels])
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


def _apply(task, episode, pert: Perturbation, tick: int, push_until: int, push_force: np.ndarray):
    """Inject one perturbation into the world; returns the push window (until tick, force)."""
    world = task.world
    if pert.kind == "mass":
        target = world.held or episode.obj
        world.set_mass(target, max(0.01, target.mass + pert.value[0]))
    elif pert.kind == "push":
        return tick + max(1, int(round(pert.duration_s * CONTROL_HZ))), np.array(pert.value)
    elif pert.kind == "joint":
        for j, offset, q in zip(world.arm, pert.value, world.joint_positions(), strict=True):
            p.resetJointState(world.robot, j, float(q + offset), physicsClientId=world.client)
    elif pert.kind == "obstacle":
        if not episode.watch:
            raise CnmpError(f"--perturb {pert}: task {task.name} has no obstacle to move")
        body = episode.watch[0]
        pos, orn = p.getBasePositionAndOrientation(body.id, physicsClientId=world.client)
        p.resetBasePositionAndOrientation(
            body.id,
            [pos[0] + pert.value[0], pos[1] + pert.value[1], pos[2]],
            orn,
            physicsClientId=world.client,
        )
        if episode.image is not None:
            episode.image = task.camera()
    return push_until, push_force
