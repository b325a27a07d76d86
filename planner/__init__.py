"""The paper's adaptive path planner (pure: numpy and scipy only)."""
