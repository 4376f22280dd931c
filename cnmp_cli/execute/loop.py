"""``execute``: the CNMP closes the control loop on the simulated UR10 (thesis §6.3).

Each control tick the CNMP is conditioned on the external goals plus the measured SM at the current phase
t_c, queried at t_c, t_c + dt and 1; the motor dims of the prediction at t_c + dt become the PD setpoint.
When the prediction at t_c and the measurement disagree by more than a threshold (normalized units, per
channel) the phase stops advancing until they agree again; a halt longer than ``max_halt_s`` ends the run
as a failure. Perturbations are injected at given phases.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cnmp_cli.errors import CnmpError
from cnmp_cli.execute.perturbations import check_perturbations
from cnmp_cli.execute.policy import LoopPolicy, SensorFilter, check_policy
from cnmp_cli.execute.rollout import Rollout
from cnmp_cli.parallel import ordered
from cnmp_cli.predict import Observation, Predictor
from cnmp_cli.sim.env import Perturbation
from cnmp_cli.sim.expert import CONTROL_HZ
from cnmp_cli.tasks import close_open_tasks, get_task, open_task, task_names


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
    check_policy(predictor, halt, condition_on)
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
    check_policy(predictor, halt, condition_on)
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
    return EpisodeLoop(task, predictor, episode, halt, condition_on).run()


class EpisodeLoop:
    """One closed-loop run, tick by tick: the scene built, the conditioning kept live, the rows recorded."""

    ROWS = Rollout.ARRAYS

    def __init__(self, task, predictor: Predictor, episode: Episode, halt: LoopPolicy, condition_on: str):
        spec = predictor.spec
        self.task, self.predictor, self.spec, self.halt, self.env = task, predictor, spec, halt, task.env
        self.scene = task.episode_scene(np.random.default_rng(episode.seed), episode.params, episode.scene)
        start_map = self.env.reset(self.scene, settle=True)
        check_perturbations(task, self.env, episode.perturbations)
        self.params = episode.params if episode.params is not None else self.env.layout.params
        self.current = [c.name for c in spec.sm_channels if condition_on == "all" or c.role == "sensor"]
        self.goals = list(episode.goals) + [
            Observation(0.0, {c.name: np.asarray(start_map[c.name]) for c in spec.sm_channels})
        ]
        self.perturbations = episode.perturbations
        self.thresholds = np.concatenate(
            [np.full(c.dim, halt.per_channel.get(c.name, getattr(halt, c.role))) for c in spec.sm_channels]
        )
        limits = task.ACTUATOR_LIMITS  # channel -> (low, high) the actuator can reach
        self.low, self.high = np.concatenate(
            [np.repeat([limits.get(c.name, (-np.inf, np.inf))], c.dim, axis=0) for c in spec.sm_channels]
        ).T
        self.dt = 1.0 / (spec.duration_s * CONTROL_HZ)
        self.max_ticks = int((spec.duration_s + halt.max_halt_s) * CONTROL_HZ * 2) + 10
        self.rows: dict[str, list] = {k: [] for k in self.ROWS}
        self.phase, self.halted_s, self.failure, self.tick, self.model_failed = 0.0, 0.0, "", 0, False
        self.sensors = SensorFilter(spec, halt.sensor_smoothing_s, halt.sensor_median_ticks)
        self.memory: list[tuple[Observation, int]] = []  # (reading, handle in the conditioning)
        self.memory_dt = halt.sensor_memory_s / spec.duration_s
        self.live, self.live_image = None, None
        self.lift_phase = None  # the phase at which the object left the table, once it has
        self.expert: int | None = None  # the expert followed (a model of several)
        self.expert_probs = np.zeros(0)  # (K,) each expert's probability this tick (a model of several)

    def run(self) -> Rollout:
        """Ticks until phase 1, a failure or ``max_ticks``; the rollout (raised with the CnmpError where
        the model failed)."""
        self.start = time.perf_counter()
        while self.phase < 1.0 and self.tick < self.max_ticks and self._tick():
            pass
        rollout = self._rollout(time.perf_counter() - self.start)
        if self.model_failed:
            error = CnmpError(self.failure + "; the arm was stopped")
            error.rollout = rollout  # type: ignore[attr-defined]
            raise error
        return rollout

    def _split(self, vector: np.ndarray) -> dict[str, np.ndarray]:
        """An SM vector (D,) as channel name -> (dim,)."""
        offsets = self.spec.offsets
        return {c.name: vector[offsets[k] : offsets[k + 1]] for k, c in enumerate(self.spec.sm_channels)}

    def _tick(self) -> bool:
        """One control tick: perturb, measure, predict, act; False where the run ends in a failure."""
        env, spec, halt, phase = self.env, self.spec, self.halt, self.phase
        if time.perf_counter() - self.start > halt.timeout_s:
            self.failure = f"ran past the wall-clock limit of {halt.timeout_s:g} s at phase {phase:.3f}"
            return False
        if self.lift_phase is None and env.lifted():
            self.lift_phase = phase
        for pert in self.perturbations:
            origin = self.lift_phase if pert.after_lift else 0.0  # None until the object has left the table
            if pert.applied_at_tick is None and origin is not None and phase >= origin + pert.at:
                pert.applied_at_tick, pert.applied_at_phase = self.tick, phase
                env.perturb(pert)
        measured_map = env.observe()
        measured = np.concatenate([np.asarray(measured_map[c.name], dtype=float) for c in spec.sm_channels])
        smoothed = self.sensors(measured_map)
        now = [Observation(phase, {n: smoothed.get(n, measured_map[n]) for n in self.current})]
        now = now if self.current else []
        pred = self._predict(now)
        if pred is None:
            return False
        planned = np.clip(pred.mean[0], self.low, self.high)  # a closure below 0 is met by an open hand
        error = np.abs(planned - measured) / spec.norm.sm_std
        halted = bool(np.any(error > self.thresholds))
        env.act(self._split(pred.mean[0] if halted else pred.mean[1]))
        values = (
            phase,
            measured,
            pred.mean[1],
            pred.std[1],
            pred.mean[2],
            halted,
            self.expert or 0,
            self.expert_probs,
        )
        for key, value in zip(self.ROWS, values, strict=True):
            self.rows[key].append(value)
        self.tick += 1
        if halted:
            self.halted_s += 1.0 / CONTROL_HZ
            if self.halted_s > halt.max_halt_s:
                self.failure = f"halted for more than {halt.max_halt_s:g} s at phase {phase:.3f}"
                return False
        else:
            self.phase = min(phase + self.dt, 1.0)
        self._remember(now)
        return True

    def _predict(self, now: list[Observation]):
        """The prediction at the phase, the next tick's phase and 1 (a ``Prediction`` of 3 rows), the
        conditioning made anew at a new camera image; None where the model failed."""
        phase = self.phase
        try:
            if self.live is None or self.env.image is not self.live_image:  # the first tick, or a new image
                self.live = self.predictor.condition(self.goals, self.params, self.env.image)
                self.live_image = self.env.image
                self.memory = [(obs, self.live.add(obs)) for obs, _ in self.memory]
            pred = self.live.predict(
                np.array([phase, min(phase + self.dt, 1.0), 1.0]), now[0] if now else None
            )
        except CnmpError as exc:
            self.failure, self.model_failed = f"the model failed at phase {phase:.3f}: {exc}", True
            return None
        if pred.expert_probs is not None:
            self.expert_probs = pred.expert_probs
            self.expert = self.halt.next_expert(pred.expert_probs, self.expert)
            pred = pred.of_expert(self.expert)
            if not (np.all(np.isfinite(pred.mean)) and np.all(np.isfinite(pred.std))):
                self.failure = f"the model failed at phase {phase:.3f}: expert {self.expert} predicted NaN"
                self.model_failed = True
                return None
        if np.any(pred.std > 50 * self.spec.norm.sm_std):
            self.failure, self.model_failed = f"sigma blew up at phase {phase:.3f}", True
            return None
        return pred

    def _remember(self, now: list[Observation]) -> None:
        """Keeps the last ``sensor_memory`` readings, one every ``sensor_memory_s``, in the conditioning."""
        memory, halt = self.memory, self.halt
        if now and halt.sensor_memory and (not memory or now[0].t - memory[-1][0].t >= self.memory_dt - 1e-9):
            memory.append((now[0], self.live.add(now[0])))
            if len(memory) > halt.sensor_memory:
                self.live.remove(memory.pop(0)[1])

    def _rollout(self, wall: float) -> Rollout:
        """Stops or settles the arm and gathers the rows and the outcome."""
        spec, env, offsets = self.spec, self.env, self.spec.offsets
        if self.failure:
            env.stop_arm()
        else:
            env.hold(0.5)  # let the object settle
        outcome = env.outcome()
        motor_dims = np.concatenate(
            [
                np.arange(offsets[k], offsets[k + 1])
                for k, c in enumerate(spec.sm_channels)
                if c.role == "motor"
            ]
        )
        if self.failure:
            outcome["success"] = False
        rows, width = self.rows, len(self.thresholds)
        pred_rows = np.asarray(rows["predicted"]) if rows["predicted"] else np.zeros((0, width))
        measured_rows = np.asarray(rows["measured"]) if rows["measured"] else np.zeros((0, width))
        outcome.update(
            {
                "failure": self.failure,
                "ticks": self.tick,
                "halt_time_s": self.halted_s,
                "tracking_error": float(
                    np.mean((np.abs(pred_rows[:-1] - measured_rows[1:]) / spec.norm.sm_std)[:, motor_dims])
                )
                if self.tick > 1
                else float("nan"),
                "control_rate_hz": self.tick / wall if wall > 0 else 0.0,
                "final_phase": self.phase,
                "lift_phase": self.lift_phase,
                **{k: v for k, v in self.scene.items() if not isinstance(v, list)},
            }
        )
        return Rollout(
            self.task.name,
            np.asarray(rows["phase"]),
            measured_rows,
            pred_rows,
            np.asarray(rows["predicted_std"]).reshape(pred_rows.shape),
            np.asarray(rows["predicted_final"]).reshape(pred_rows.shape),
            np.asarray(rows["halted"], dtype=bool),
            self.perturbations,
            outcome,
            list(spec.sm_channels),
            self.scene,
            np.asarray(rows["expert"], dtype=np.int64),
            np.asarray(rows["expert_probs"], dtype=np.float64).reshape(self.tick, len(self.expert_probs)),
        )
