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
from rrt_ray.envs.protocol import BatchStep, BatchedEnv
from rrt_ray.learner.forest_policy import episode_memory
from rrt_ray.learner.numpy_q import NumpyQ, Weights
from rrt_ray.learner.threads import blas_pinned


def greedy_returns(env, q: NumpyQ, seeds: list[int]) -> tuple[np.ndarray, int]:
    """Run one greedy episode per seed, all in lockstep so the Q forward is batched."""
    returns, steps, _ = greedy_episodes(env, q, seeds)
    return returns, steps


def greedy_episodes(env, q: NumpyQ, seeds: list[int]) -> tuple[np.ndarray, int, np.ndarray]:
    """`greedy_returns`, and for each episode whether it ended by termination (before the time limit)."""
    starts = [env.reset(s) for s in seeds]
    states = np.stack([s for s, _ in starts]).astype(np.float64)
    obs = np.stack([o for _, o in starts])
    n = len(seeds)
    elapsed = np.zeros(n, np.int64)
    returns = np.zeros(n, np.float64)
    terminated = np.zeros(n, bool)
    live = np.arange(n)
    steps = 0
    memory = episode_memory(q, n)  # a policy that learns from its own episode
    while len(live):
        actions = (q(obs[live]) if memory is None else memory(live, obs[live])).argmax(axis=1)
        res = step_rows(env, states[live], elapsed[live], actions)
        states[live], obs[live], terminated[live] = res.state, res.obs, res.terminated
        if memory is not None:
            memory.observe(live, actions, res.reward, obs[live], res.terminated)
        returns[live] += res.reward
        elapsed[live] += 1
        steps += len(live)
        live = live[~(res.terminated | res.truncated)]
    return returns, steps, terminated


def step_rows(env, states: np.ndarray, elapsed: np.ndarray, actions: np.ndarray) -> BatchStep:
    """One step of every live episode: the env's vectorised dynamics where it has them (each row equal to
    `step_from`, tests/unit/test_batched_dynamics.py), else `step_from` row by row."""
    if isinstance(env, BatchedEnv) and env.batched:
        return env.step_many(states, elapsed, actions)
    rows = [env.step_from(s, int(e), int(a)) for s, e, a in zip(states, elapsed, actions.tolist())]
    return BatchStep(np.stack([r.state for r in rows]), np.stack([r.obs for r in rows]),
                     np.array([r.reward for r in rows], np.float64), np.array([r.terminated for r in rows], bool),
                     np.array([r.truncated for r in rows], bool))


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
