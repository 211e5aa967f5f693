"""Tasks: what a roll-out is judged by (cost with named components) and what a teacher sees."""

from coachd.learning.tasks.base import CostBreakdown, Task
from coachd.learning.tasks.viapoint import ViaPointTask

__all__ = ["CostBreakdown", "Task", "ViaPointTask"]
