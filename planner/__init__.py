"""The paper's adaptive path planner (pure: numpy and scipy only)."""

from planner.adapt import adapt
from planner.model import AdaptResult, Path, Plan
from planner.params import FAST, QUALITY, PlannerParams
from planner.record import from_record, to_record
from planner.solve import plan

__all__ = [
    "FAST", "QUALITY", "AdaptResult", "Path", "Plan", "PlannerParams", "adapt", "from_record",
    "plan", "to_record",
]
