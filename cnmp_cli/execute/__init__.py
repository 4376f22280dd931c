"""``execute``: the CNMP closes the control loop on the simulated UR10 (thesis §6.3).

The modules: ``loop`` (``execute``, ``evaluate``, one episode tick by tick), ``policy`` (how the loop
conditions and halts, the sensor filter), ``perturbations`` (``--perturb`` specs), ``rollout`` (what a run
did).
"""

from cnmp_cli.execute.loop import (
    Episode,
    EpisodeJob,
    EpisodeLoop,
    evaluate,
    execute,
    robot_task,
    run_episode,
    run_episode_job,
)
from cnmp_cli.execute.perturbations import (
    JOINT_KNOCK_MAX,
    PERTURB_GRAMMAR,
    check_perturbations,
    parse_perturbation,
)
from cnmp_cli.execute.policy import LoopPolicy, SensorFilter, check_policy
from cnmp_cli.execute.rollout import Rollout
from cnmp_cli.sim.env import Perturbation

__all__ = [
    "JOINT_KNOCK_MAX",
    "PERTURB_GRAMMAR",
    "Episode",
    "EpisodeJob",
    "EpisodeLoop",
    "LoopPolicy",
    "Perturbation",
    "Rollout",
    "SensorFilter",
    "check_perturbations",
    "check_policy",
    "evaluate",
    "execute",
    "parse_perturbation",
    "robot_task",
    "run_episode",
    "run_episode_job",
]
