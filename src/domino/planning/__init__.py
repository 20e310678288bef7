"""Batched CEM and the MPC agent (context from history, adaptive head selection, TS-∞ particles)."""

from domino.planning.agent import MPCAgent, PlannerConfig, RandomAgent, matmul_precision
from domino.planning.cem import CEMConfig, cem_plan
from domino.planning.optimizer import sample_candidates, shift_plan, truncated_standard_normal
from domino.planning.model import History, PlanningModel, check_model

__all__ = [
    "CEMConfig", "History", "MPCAgent", "PlannerConfig", "PlanningModel", "RandomAgent", "cem_plan", "check_model",
    "matmul_precision", "sample_candidates", "shift_plan", "truncated_standard_normal",
]

from domino.planning.oracle import NoTrueDynamicsError, OracleAgent, has_true_dynamics  # noqa: E402

__all__ += ["NoTrueDynamicsError", "OracleAgent", "has_true_dynamics"]
