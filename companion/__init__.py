"""GoalSwarm companion: the per-drone process (perceive, map, coordinate, navigate)."""

__version__ = "0.1.0"
