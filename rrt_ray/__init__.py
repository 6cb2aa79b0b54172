"""rrt-ray: RRT-based sample collection for DQN (RRT-RL), distributed on Ray."""

__version__ = "0.1.0"
__all__ = ["load_policy", "__version__"]


def __getattr__(name: str):
    # lazy: `import rrt_ray` stays light (no torch, no gymnasium); the loader comes in on first use
    if name == "load_policy":
        from rrt_ray.evaluation.policy import load_policy

        return load_policy
    raise AttributeError(f"module 'rrt_ray' has no attribute {name!r}")
