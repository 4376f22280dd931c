"""``--perturb`` specs (``mass:+1.5@0.45``, ``push:[0,40,0]@0.3:0.1``, ...) and what a scene can take."""

from __future__ import annotations

import math
import re

import numpy as np

from cnmp_cli.errors import CnmpError
from cnmp_cli.sim.env import Perturbation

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


JOINT_KNOCK_MAX = math.pi / 2  # rad: a joint perturbation beyond this is not a knock


def check_perturbations(task, env, perturbations: list[Perturbation]) -> None:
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
