from rrt_ray.tree.forest import Forest
from rrt_ray.tree import guidance

__all__ = ["Forest", "guidance"]
