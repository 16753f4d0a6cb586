"""Evaluation: time association, metrics (ATE, RPE, success rates, Grubbs), the Freiburg
relations metric, tables, plots and the HTML report."""

from fgloc.eval.metrics import BOUNDS, TrajectoryEvaluation, evaluate_trajectory
from fgloc.eval.relations import RelationsEvaluation, evaluate_relations

__all__ = ["BOUNDS", "RelationsEvaluation", "TrajectoryEvaluation", "evaluate_relations", "evaluate_trajectory"]
