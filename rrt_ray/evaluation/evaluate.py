"""The one evaluator every arm is scored by.

Greedy policy, E episodes from fixed test seeds (disjoint from every training seed), Gymnasium's
standard rewards and time limits even when training used shaping; mean ± std of the returns.
A second, disjoint set of validation seeds is scored in the same batched call (`eval/val_*`): the
summaries pick snapshots on it, so the test scores they report were not used to choose them.
The `paper_style` figure (one greedy episode from the paper's fixed start, under the training
reward and limit) is reported separately so it can be set beside the paper's tables.
"""

from __future__ import annotations

import numpy as np

from rrt_ray.config import EnvConfig
from rrt_ray.envs import get_spec, make_env
from rrt_ray.learner.network import NumpyQ, Weights
from rrt_ray.learner.threads import blas_pinned


def greedy_returns(env, q: NumpyQ, seeds: list[int]) -> tuple[np.ndarray, int]:
    """Run one greedy episode per seed, all in lockstep so the Q forward is batched."""
    returns, steps, _ = greedy_episodes(env, q, seeds)
    return returns, steps


def greedy_episodes(env, q: NumpyQ, seeds: list[int]) -> tuple[np.ndarray, int, np.ndarray]:
    """`greedy_returns`, and for each episode whether it ended by termination (before the time limit)."""
    n = len(seeds)
    starts = [env.reset(s) for s in seeds]
    states = [s for s, _ in starts]
    obs = np.stack([o for _, o in starts])
    elapsed = np.zeros(n, np.int64)
    returns = np.zeros(n, np.float64)
    terminated = np.zeros(n, bool)
    live = list(range(n))
    steps = 0
    while live:
        actions = q(obs[live]).argmax(axis=1)
        still = []
        for i, a in zip(live, actions.tolist()):
            res = env.step_from(states[i], int(elapsed[i]), a)
            states[i], obs[i] = res.state, res.obs
            elapsed[i] += 1
            returns[i] += res.reward
            terminated[i] = res.terminated
            steps += 1
            if not (res.terminated or res.truncated):
                still.append(i)
        live = still
    return returns, steps, terminated


class Evaluator:
    def __init__(self, *, env_cfg: EnvConfig, eval_cfg, activation: str | tuple[str, ...] = "relu"):
        # scoring env: the same Gymnasium id with standard rewards and Gymnasium's own time limit
        self.env = make_env(EnvConfig(id=env_cfg.id))
        # paper_style: the training env as configured (shaping / step cap included)
        self.train_env = make_env(env_cfg)
        self.seeds = [eval_cfg.seed_base + i for i in range(eval_cfg.episodes)]
        self.val_seeds = [eval_cfg.validation_seed_base + i for i in range(eval_cfg.validation_episodes)]
        self.paper_seed = eval_cfg.paper_style_seed
        self.activation = activation
        # success: the episode terminated where termination is the goal (MountainCar, MiniGrid), else it
        # lasted to the time limit (CartPole)
        self.goal_on_termination = get_spec(env_cfg.id).goal_on_termination
        self.env_steps = 0  # evaluation steps: reported, never counted as training samples

    def __call__(self, weights: Weights) -> dict[str, float]:
        return self.score(NumpyQ(weights, self.activation))

    def score(self, q) -> dict[str, float]:
        """Any obs -> Q values callable (a saved policy of any kind): the greedy action is its argmax."""
        with blas_pinned():  # numpy's BLAS at one thread; a learner in this process keeps torch's threads
            both, steps, ended = greedy_episodes(self.env, q, self.seeds + self.val_seeds)  # one lockstep batch
            paper, paper_steps = greedy_returns(self.train_env, q, [self.paper_seed])
        returns, val = both[:len(self.seeds)], both[len(self.seeds):]
        success = ended if self.goal_on_termination else ~ended
        test_ok, val_ok = success[:len(self.seeds)], success[len(self.seeds):]
        self.env_steps += steps + paper_steps
        out = {
            "eval/return_mean": float(returns.mean()),
            "eval/return_std": float(returns.std()),
            "eval/return_min": float(returns.min()),
            "eval/return_max": float(returns.max()),
            "eval/episodes": float(len(returns)),
            "eval/success_rate": float(test_ok.mean()),
            "eval/paper_style_return": float(paper[0]),
        }
        if len(val):
            out.update({"eval/val_return_mean": float(val.mean()), "eval/val_return_std": float(val.std()),
                        "eval/val_episodes": float(len(val)), "eval/val_success_rate": float(val_ok.mean())})
        return out
