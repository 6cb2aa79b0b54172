"""Wall time to Gymnasium's solved threshold: the best rrt configuration vs RLlib's DQN as its users drive it.

rrt        configs/best/<env>.yaml, arm rrt only, through `rrt_ray.arms.run.run` (tree growth, training and
           our evaluator all timed); solved = the first evaluation whose validation mean (50 fixed seeds,
           greedy) reaches the threshold (CartPole 475, MountainCar -110)
rllib_dqn  `DQNConfig().environment(env_id)` with RLlib's defaults for the model, replay, exploration,
           sampling and training intensity, driven by its own `algo.train()` loop; solved = the first
           iteration whose greedy RLlib evaluation (`evaluation_interval=1`, 50 episodes, explore off: the
           same number of greedy episodes as our validation) reaches the threshold.
Both run one after the other in this process on this machine; we print each wall time and the ratio.
A run that does not solve within --max-seconds is stopped there and reported as a lower bound.

    .venv/bin/python benchmarks/time_to_solve.py [--envs CartPole-v1 MountainCar-v0] [--max-seconds 600]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from rrt_ray.arms.run import run
from rrt_ray.config import load_config
from rrt_ray.envs import get_spec

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "best"
NAMES = {"CartPole-v1": "cartpole", "MountainCar-v0": "mountaincar", "Acrobot-v1": "acrobot"}


class Solved(Exception):
    pass


def rrt_time(env_id: str, threshold: float, max_s: float) -> tuple[float | None, float, dict]:
    cfg = load_config(CONFIGS / f"{NAMES[env_id]}.yaml", overrides=["run.arms=[rrt]"])
    t0 = time.perf_counter()
    seen: dict = {}

    def on_row(row: dict) -> None:
        val = row.get("eval/val_return_mean")
        seen.update(updates=row.get("updates"), env_steps=row.get("env_steps"), val=val)
        if val is not None and val >= threshold:
            raise Solved
        if time.perf_counter() - t0 > max_s:
            raise TimeoutError

    with tempfile.TemporaryDirectory() as d:
        try:
            run(cfg, run_dir=Path(d), on_row=on_row)
        except Solved:
            return time.perf_counter() - t0, time.perf_counter() - t0, seen
        except TimeoutError:
            pass
    return None, time.perf_counter() - t0, seen


def rllib_time(env_id: str, threshold: float, max_s: float) -> tuple[float | None, float, dict]:
    import ray
    from ray.rllib.algorithms.dqn import DQNConfig

    t0 = time.perf_counter()
    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False)
    cfg = (DQNConfig().environment(env_id)
           .evaluation(evaluation_interval=1, evaluation_duration=50, evaluation_duration_unit="episodes",
                       evaluation_config=DQNConfig.overrides(explore=False))
           .debugging(seed=0))
    algo = cfg.build_algo()
    seen: dict = {}
    try:
        while time.perf_counter() - t0 < max_s:
            result = algo.train()
            value = result.get("evaluation", {}).get("env_runners", {}).get("episode_return_mean")
            seen.update(iterations=result.get("training_iteration"),
                        env_steps=result.get("env_runners", {}).get("num_env_steps_sampled_lifetime"), val=value)
            if value is not None and np.isfinite(value) and value >= threshold:
                return time.perf_counter() - t0, time.perf_counter() - t0, seen
    finally:
        algo.stop()
    return None, time.perf_counter() - t0, seen


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=["CartPole-v1", "MountainCar-v0"])
    ap.add_argument("--max-seconds", type=float, default=600.0, help="wall cap per arm and env")
    args = ap.parse_args()
    print(f"# time to solve, {platform.processor() or platform.machine()}, python {platform.python_version()}, "
          f"cap {args.max_seconds:.0f} s per arm")
    print("| env | threshold | rrt (best config) s | at | RLlib DQN (defaults) s | at | RLlib time / rrt time |")
    print("|---|---|---|---|---|---|---|")
    for env_id in args.envs:
        threshold = get_spec(env_id).solved_threshold
        r, r_wall, r_seen = rrt_time(env_id, threshold, args.max_seconds)
        l, l_wall, l_seen = rllib_time(env_id, threshold, args.max_seconds)
        rs = f"{r:.1f}" if r is not None else f"> {r_wall:.0f} (not solved, last val {r_seen.get('val')})"
        ls = f"{l:.1f}" if l is not None else f"> {l_wall:.0f} (not solved, last eval {l_seen.get('val')})"
        if r is not None and l is not None:
            ratio = f"{l / r:.1f}"
        elif r is not None:
            ratio = f"> {l_wall / r:.1f} (lower bound)"
        else:
            ratio = "n/a (rrt not solved)"
        print(f"| {env_id} | {threshold:g} | {rs} | {r_seen.get('updates')} updates, {r_seen.get('env_steps')} steps | "
              f"{ls} | {l_seen.get('iterations')} iterations, {l_seen.get('env_steps')} steps | {ratio} |", flush=True)


if __name__ == "__main__":
    main()
