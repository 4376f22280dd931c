"""``predict``: condition a trained CNMP on observations and predict the whole trajectory.

Conditions are given in the user's units on any subset of the SM channels, at phase t in [0, 1]. The
modules: ``conditions`` (what the user gives), ``predictor`` (``Predictor``, ``Ensemble``), ``evaluation``
(the command's prediction and each held-out demo's error).
"""

from cnmp_cli.predict.conditions import (
    COND_GRAMMAR,
    Observation,
    parse_condition,
    parse_params,
    read_conditions,
)
from cnmp_cli.predict.evaluation import (
    DemoError,
    RunPrediction,
    SplitErrors,
    check_demos_fit,
    held_out_errors,
    predict_run,
    split_errors,
)
from cnmp_cli.predict.predictor import (
    Conditioned,
    Ensemble,
    EnsembleConditioned,
    Prediction,
    Predictor,
    load_predictor,
)

__all__ = [
    "COND_GRAMMAR",
    "Conditioned",
    "DemoError",
    "Ensemble",
    "EnsembleConditioned",
    "Observation",
    "Prediction",
    "Predictor",
    "RunPrediction",
    "SplitErrors",
    "check_demos_fit",
    "held_out_errors",
    "load_predictor",
    "parse_condition",
    "parse_params",
    "predict_run",
    "read_conditions",
    "split_errors",
]
