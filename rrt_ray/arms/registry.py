"""The arm table: an arm's name (and, for `rrt`, run.mode) -> the function that runs it on a Context.

The only module that imports every kind of arm; the RLlib and SB3 arms and online mode are imported only
when asked for. Nothing an arm module imports depends on this one, so the table closes no cycle.
"""

from __future__ import annotations

from typing import Callable

from rrt_ray.arms.context import ArmResult, Context
from rrt_ray.arms.protocol import run_dqn, run_fixed_buffer, run_rrt_paper


def run_rllib_dqn(ctx: Context) -> ArmResult:
    # RLlib only when asked for; baselines.rllib_settings: its tuned example, or our dqn arm's settings
    if ctx.cfg.baselines.rllib_settings == "tuned_example":
        from rrt_ray.arms.rllib.tuned import run_arm
    else:
        from rrt_ray.arms.rllib.baseline import run_arm

    return run_arm(ctx)


def run_rllib_rrt(ctx: Context) -> ArmResult:
    from rrt_ray.arms.rllib.rrt import run_arm

    return run_arm(ctx)


def run_sb3_dqn(ctx: Context) -> ArmResult:
    from rrt_ray.arms.sb3_baseline import run_arm  # stable_baselines3 only when asked for

    return run_arm(ctx)


ARMS = {"fixed_buffer": run_fixed_buffer, "dqn": run_dqn, "rllib_dqn": run_rllib_dqn, "rllib_rrt": run_rllib_rrt,
        "sb3_dqn": run_sb3_dqn}


def arm_runner(arm: str, mode: str) -> Callable[[Context], ArmResult] | None:
    """The runner of `arm`; `rrt` is the paper's protocol (mode `paper`) or the online loop."""
    if arm == "rrt":
        return run_rrt_paper if mode == "paper" else _online_runner()
    return ARMS.get(arm)


def _online_runner():
    from rrt_ray.arms.online import run_rrt_online  # issue: online mode lives with the distributed loop

    return run_rrt_online
