"""The simulated UR10 as an environment, in the style of robomimic's ``EnvBase``, one implementation for
every ur10-* task: ``reset(scene)`` builds the scene, ``observe()`` reads the SM channels through the
task's channel table, ``act(setpoint)`` runs one control tick, ``perturb(p)`` injects an event,
``outcome()`` judges the task from the simulation and ``render()`` draws a frame.

The task (``cnmp_cli.tasks.robot``) says what a scene holds (``build``), what each channel reads
(``readers``) and where the object must end (``target``); this class does the rest alike for all.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cnmp_cli.errors import CnmpError
from cnmp_cli.sim.expert import CONTROL_HZ, SUBSTEPS
from cnmp_cli.sim.world import FINGER_OPEN, TABLE_TOP, Body, World

RENDER_SIZE = (200, 150)
GRASPING = 0.5  # a commanded gripper closure above which the hand holds what both fingers touch
PLACE_TOLERANCE_M = 0.03


READERS: dict[str, Callable[[World], np.ndarray]] = {  # channel name -> what the sensors read
    "joints": World.joint_positions,  # (6,) rad
    "gripper": lambda w: np.array([w.gripper_closure()]),  # (1,) commanded closure, 0 open .. 1 closed
    "fingers": World.finger_positions,  # (2,) m from the centre, as measured
    "aperture": lambda w: np.array([w.finger_positions().sum()]),  # (1,) m between the fingers
    "wrench": World.wrench,  # (6,) N, N m at the wrist
    "tcp": lambda w: w.tcp_pose()[0],  # (3,) m
}


LIFT_M = 0.01  # an object held this far above its resting height has left the table


@dataclass
class Layout:
    """What ``build`` put in the world for one scene: the object to move, where it must end (x, y), the
    bodies that must not be touched, those a perturbation may move, gamma (P,) if the task has it, the
    scene it was built from, and the bodies a camera draws where they stood when the scene was built
    ((body, position (3,), orientation (4,)), as every demo's image saw them)."""

    obj: Body
    target: np.ndarray
    watch: list[Body] = field(default_factory=list)
    movable: list[Body] = field(default_factory=list)
    params: np.ndarray | None = None
    scene: dict = field(default_factory=dict)
    staged: list[tuple[Body, np.ndarray, np.ndarray]] = field(default_factory=list)


@dataclass
class Perturbation:
    """An event at phase ``at``: ``kind`` with ``value`` (kg; N; m; rad) lasting ``duration_s`` (push).
    ``after_lift``: ``at`` counts from the phase at which the episode's object left the table (the
    event, not a fixed phase); it is not applied in an episode where the object never leaves it.
    ``seen`` (an obstacle move): the camera image is re-rendered; False moves the obstacle unseen (the
    counterfactual run of a model that does not see the move)."""

    kind: str
    value: list[float]
    at: float
    duration_s: float = 0.0
    applied_at_tick: int | None = None
    after_lift: bool = False
    applied_at_phase: float | None = None
    seen: bool = True

    def __str__(self) -> str:
        value = (
            f"{self.value[0]:+g}"
            if self.kind == "mass"
            else "[" + ",".join(f"{v:g}" for v in self.value) + "]"
        )
        tail = f":{self.duration_s:g}" if self.kind == "push" else ""
        at = (f"lift+{self.at:g}" if self.at else "lift") if self.after_lift else f"{self.at:g}"
        return f"{self.kind}:{value}@{at}{tail}" + ("" if self.seen else " (unseen)")


class RobotEnv:
    """One task's episodes in one PyBullet world (reused from episode to episode)."""

    def __init__(self, task) -> None:
        self.task = task
        self.world = World()
        self.layout: Layout | None = None
        self.image: np.ndarray | None = None  # the camera's current view, for tasks with an image channel
        self.touched = False
        self.touched_watch: dict[int, int] = {}  # index in layout.watch -> the first tick it was touched
        self.frames: list[np.ndarray] | None = None  # rendered frames while capturing a GIF
        self.ticks = 0
        self._push_ticks, self._push_force = 0, np.zeros(3)

    # --- the protocol ------------------------------------------------------------------------------------
    def reset(self, scene: dict, settle: bool = False) -> dict[str, np.ndarray]:
        """Clear the world, build ``scene`` (the arm at the demos' start) and return the first observation;
        ``settle``: let the arm rest there for the task's ``start_settle_steps`` first (execution)."""
        self.world.clear()
        self.layout = self.task.build(self.world, scene)
        if settle:
            self.world.step(self.task.start_settle_steps)
        self.image = self.task.camera(self.world, self.layout) if self.task.image_channel else None
        self._rest_z = float(self.world.pose(self.layout.obj)[0][2])
        self.touched = False
        self.touched_watch = {}
        self.ticks = 0
        self._push_ticks, self._push_force = 0, np.zeros(3)
        return self.observe()

    def observe(self) -> dict[str, np.ndarray]:
        """The SM channels as the sensors read them now: name -> (dim,) (the task's channel table)."""
        return {name: np.asarray(read(self.world), dtype=float) for name, read in self.task.readers.items()}

    def act(self, setpoint: dict[str, np.ndarray]) -> None:
        """One control tick (``SUBSTEPS`` physics steps) toward the motor values ``setpoint``: joint angles
        (``joints``) or a TCP position through IK (``tcp``), and the gripper closure; the joint setpoint is
        interpolated within the tick, the hand holds what both fingers touch above ``GRASPING`` closure
        and lets go below it."""
        w = self.world
        q_target = setpoint["joints"] if "joints" in setpoint else w.ik(setpoint["tcp"])
        closure = float(np.clip(setpoint["gripper"][0], 0.0, 1.0))
        q_from = w.q_command.copy()
        for sub in range(1, SUBSTEPS + 1):
            if self._push_ticks > 0:
                w.push_hand(self._push_force)
            w.command(q_from + (q_target - q_from) * sub / SUBSTEPS, (1.0 - closure) * FINGER_OPEN)
            w.step()
            if w.held is None and closure > GRASPING:
                w.grasp(self.layout.obj)
            elif w.held is not None and closure < GRASPING:
                w.release()
        self._push_ticks = max(0, self._push_ticks - 1)
        for k, body in enumerate(self.layout.watch):
            if k not in self.touched_watch and w.hand_touches(body.id):
                self.touched_watch[k] = self.ticks
        self.touched = self.touched or bool(self.touched_watch)
        self.capture(self.ticks)
        self.ticks += 1

    def lifted(self) -> bool:
        """Whether the hand holds the object clear of the table: held, and LIFT_M above where it rested."""
        obj = self.layout.obj
        return self.world.held is obj and float(self.world.pose(obj)[0][2]) > self._rest_z + LIFT_M

    def perturb(self, pert: Perturbation) -> None:
        """Inject ``pert`` now; one clear error where the task has nothing it could act on."""
        w, layout = self.world, self.layout
        if pert.kind == "mass":
            body = w.held or layout.obj
            w.set_mass(body, max(0.01, body.mass + pert.value[0]))
        elif pert.kind == "push":
            self._push_ticks = max(1, int(round(pert.duration_s * CONTROL_HZ)))
            self._push_force = np.asarray(pert.value, dtype=float)
        elif pert.kind == "joint":
            w.knock_joints(pert.value)
        elif pert.kind == "obstacle":
            if not layout.movable:
                raise CnmpError(f"--perturb {pert}: task {self.task.name} has no obstacle to move")
            w.move_body(layout.movable[0], pert.value)
            if self.image is not None and pert.seen:
                self.image = self.task.camera(w, layout)
        else:
            raise CnmpError(f"--perturb {pert}: unknown kind {pert.kind!r}")

    def outcome(self, touched: bool | None = None) -> dict:
        """Task success, judged from the simulation alike for the expert's demos and for ``execute``: the
        object released, upright, on the table within 3 cm of its target, and no watched body touched
        (``touched``: as the expert's recording saw it; default, as ``act`` saw it)."""
        w, layout = self.world, self.layout
        touched = self.touched if touched is None else touched
        pos, _ = w.pose(layout.obj)
        error = float(np.linalg.norm(pos[:2] - self.task.target(w, layout)))
        upright = w.upright(layout.obj)
        placed = error < PLACE_TOLERANCE_M and upright and w.held is None and pos[2] < TABLE_TOP + 0.3
        return {
            "success": bool(placed and not touched),
            "placement_error_m": error,
            "upright": upright,
            "touched": touched,
            "touched_watch": {str(k): tick for k, tick in sorted(self.touched_watch.items())},
        }

    def render(self) -> np.ndarray:
        """An RGB frame (150, 200, 3) uint8 of the workcell, for GIFs."""
        return self.world.perspective_image(*RENDER_SIZE)

    # --- around the episodes -----------------------------------------------------------------------------
    def hold(self, seconds: float) -> None:
        """Let the world run ``seconds`` with the setpoint held (the object settles)."""
        self.world.step(int(round(seconds * CONTROL_HZ)) * SUBSTEPS)

    def stop_arm(self) -> None:
        """Stop the arm where it is (after a failure)."""
        self.world.command(self.world.joint_positions())
        self.world.step(SUBSTEPS)

    def start_capture(self) -> None:
        self.frames = []

    def capture(self, tick: int) -> None:
        """Keep a frame of every second control tick while capturing."""
        if self.frames is not None and tick % 2 == 0:
            self.frames.append(self.render())

    def save_capture(self, path) -> None:
        """Write the captured frames as a GIF and stop capturing."""
        frames, self.frames = self.frames, None
        save_gif(frames, path)

    def close(self) -> None:
        self.world.close()


def save_gif(frames: list[np.ndarray] | None, path) -> None:
    """Write ``frames`` (each (H, W, 3) uint8, every second control tick) as a GIF played at the control
    rate."""
    from pathlib import Path

    from PIL import Image

    path = Path(path)
    if not frames:
        raise CnmpError(f"--render {path}: no frames were captured")
    images = [Image.fromarray(f) for f in frames]
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(2000 / CONTROL_HZ), loop=0)
