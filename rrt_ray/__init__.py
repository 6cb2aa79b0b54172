"""rrt-ray: RRT-based sample collection for DQN (RRT-RL), distributed on Ray."""

__version__ = "0.1.0"
