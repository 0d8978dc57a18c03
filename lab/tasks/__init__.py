"""Manipulation tasks: objects in the MuJoCo scene (a door, a cart, a box to carry), a
grasp switched on at run time, and each task's progress."""

from lab.tasks.grasp import Grasp, add_grasps
from lab.tasks.objects import At
from lab.tasks.task import TASKS, TaskSpec, TaskState

__all__ = ["TASKS", "At", "Grasp", "TaskSpec", "TaskState", "add_grasps"]
