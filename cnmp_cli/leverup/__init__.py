"""The thesis's chapter 3: which corners of a flat object support it when it is levered up at a point of
one of its edges, predicted from the force point alone (ForcePose) or with shape contexts (ShapeCon).

- ``random_polygon``: 3-10 corners on a circle of radius 20 cm, scaled by a factor in [1, 3], ordered by
  angle (§3.1.4); ``lever_up``: the prism lies flat on a plane in PyBullet, an upward force at the point
  grows slowly (``RAMP_S``) until the prism has tilted by ``TILT`` rad, and the corners still on the ground
  are the labels; ``pivot_supports``: the quasi-static rule those labels follow but for near ties.
- ``shape_context``: per corner a log-polar histogram (10 rings x 20 wedges, the first wedge along the edge
  to the next corner) of contour points sampled uniformly along the edges, the shape scaled to fit a 1x1
  window by its diameter, normalized to sum to one (200 features); ``force_pose``: the force point in
  each corner's frame (origin at the corner, y towards the previous corner), scaled like the shape.
- ``record_lever_up`` writes ``/shapes/shape_<i>/{corners, force_points, force_edges, labels}`` (HDF5, a
  sibling of the demonstration format, ``format="cnmp-lever-up"``); ``fit_and_score`` trains an MLP (50
  sigmoid units, cross-entropy) and an SVM on both feature sets (the shape context scaled as one block:
  ``BlockScaler``) and reports corner- and shape-level accuracy.
- ``MIRROR`` (off by default): a lever-up is mirror symmetric, so the learners may train on the training
  shapes and their mirror images (``mirrored``), a corner's score the mean of its scores in the shape and in
  the shape's mirror image, where it is seen from its other neighbour.
- ``DECODE``: a lever-up rests on an edge, so a case's supports are the two corners of the edge whose
  scores sum highest ("edge"); the thesis classifies each corner on its own ("corner").

The modules: ``shapes``, ``features``, ``dataset`` (the file), ``learners``, ``evaluation``, ``report``.
Shapes: K corners, F force points (5 per edge), 200 shape-context features.
"""

from cnmp_cli.leverup.dataset import FORMAT, load_lever_up, record_lever_up, recorded_lift, records_this_lift
from cnmp_cli.leverup.evaluation import learning_curve, split_shapes, type_halves, type_matrix
from cnmp_cli.leverup.features import contour, force_pose, normalized, shape_context
from cnmp_cli.leverup.learners import (
    DECODE,
    DECODES,
    MIRROR,
    MLP,
    QUICK_MLP,
    SCALING,
    SVM_C,
    SVM_MAX_ROWS,
    BlockScaler,
    Supports,
    cases_right,
    classifiers,
    features,
    fit_and_score,
    shape_accuracy,
)
from cnmp_cli.leverup.report import THESIS, write_report
from cnmp_cli.leverup.shapes import (
    NEAR_TIE,
    POINTS_PER_EDGE,
    RADIUS,
    Shape,
    centroid,
    draw_shape,
    force_points,
    mirrored,
    pivot_ratios,
    pivot_supports,
    random_polygon,
)

__all__ = [
    "BlockScaler",
    "DECODE",
    "DECODES",
    "FORMAT",
    "MIRROR",
    "MLP",
    "NEAR_TIE",
    "POINTS_PER_EDGE",
    "QUICK_MLP",
    "RADIUS",
    "SCALING",
    "SVM_C",
    "SVM_MAX_ROWS",
    "Shape",
    "Supports",
    "THESIS",
    "cases_right",
    "centroid",
    "classifiers",
    "contour",
    "draw_shape",
    "features",
    "fit_and_score",
    "force_points",
    "force_pose",
    "learning_curve",
    "load_lever_up",
    "mirrored",
    "normalized",
    "pivot_ratios",
    "pivot_supports",
    "random_polygon",
    "record_lever_up",
    "recorded_lift",
    "records_this_lift",
    "shape_accuracy",
    "shape_context",
    "split_shapes",
    "type_halves",
    "type_matrix",
    "write_report",
]
