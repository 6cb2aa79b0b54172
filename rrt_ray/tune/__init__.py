"""Sweeps with Ray Tune: sweep files as data (`sweep`) and every trial as one Tune trainable (`tuner`).

Named `rrt_ray.tune`; Ray's is always imported absolutely (`from ray import tune`), never shadowed.
"""
