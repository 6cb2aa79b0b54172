from rrt_ray.buffer.uniform import UniformReplay

__all__ = ["UniformReplay"]
