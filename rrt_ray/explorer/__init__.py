"""Sample collectors: the RRT explorer and the baselines' random-walk and epsilon-greedy collectors.

All are plain classes with `grow(n) -> Transitions`, `set_weights(version, weights)` and `stats()`;
`rrt_ray.explorer.actor` is the only module here that imports Ray.
"""

from rrt_ray.explorer.collectors import EpsilonGreedyCollector, RandomWalkCollector
from rrt_ray.explorer.explorer import Explorer

__all__ = ["Explorer", "RandomWalkCollector", "EpsilonGreedyCollector"]
