"""Stable-Baselines3's DQN as its users run it (arm `sb3_dqn`), scored by our evaluator.

    hyperparameters(id)    RL Zoo's tuned DQN settings for the env (or the documented default), with overrides
    q_net_weights(model)   SB3's q_net -> our QNetwork `net.{i}` layout (both plain MLPs on raw observations)
    run_arm(ctx)           `model.learn(total_timesteps=budget)` on the standard Gymnasium env; a callback
                           scores snapshots with the one evaluator and stops at exactly the env-step budget

SB3 finishes a whole `train_freq` block before it checks the budget (CartPole, train_freq 256, would run
to 5,120 of 5,000 steps); the callback returning False at the budget keeps the count exact. It stops only
inside a block: a budget on a block boundary is reached by `learn()` itself, after that block's updates.
This module alone imports stable_baselines3 (a core dependency, imported only when the arm runs).
"""

from __future__ import annotations

import random
import time

import numpy as np
import torch

from rrt_ray.arms.context import ArmResult
from rrt_ray.evaluation.evaluate import Evaluator
from rrt_ray.learner.numpy_q import Weights
from rrt_ray.types import Transitions

RL_ZOO_SOURCE = "rl_zoo3 2.9.2 rl_zoo3/hyperparams/dqn.yml"
RL_ZOO = {  # MlpPolicy, net_arch [256, 256] (ReLU, SB3's default), no normalisation; n_timesteps left out
    "CartPole-v1": dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1_000, gamma=0.99,
                        target_update_interval=10, train_freq=256, gradient_steps=128, exploration_fraction=0.16,
                        exploration_final_eps=0.04),
    "Acrobot-v1": dict(learning_rate=6.3e-4, batch_size=128, buffer_size=50_000, learning_starts=0, gamma=0.99,
                       target_update_interval=250, train_freq=4, gradient_steps=-1, exploration_fraction=0.12,
                       exploration_final_eps=0.1),
    "MountainCar-v0": dict(learning_rate=4e-3, batch_size=128, buffer_size=10_000, learning_starts=1_000, gamma=0.98,
                           target_update_interval=600, train_freq=16, gradient_steps=8, exploration_fraction=0.2,
                           exploration_final_eps=0.07),
}
DEFAULT_ENV = "Acrobot-v1"
"""An env RL Zoo has no entry for (a plug-in env) gets RL Zoo's Acrobot settings: a tuned classic-control set
that learns from the first step and copies the target every 250 steps. SB3's own defaults (buffer 1e6,
learning_starts 100, target_update_interval 10,000, lr 1e-4) are Atari-sized: at a budget of a few thousand
env steps the target would never be copied."""
NET_ARCH = [256, 256]
INT_KEYS = {"batch_size", "buffer_size", "learning_starts", "target_update_interval", "train_freq", "gradient_steps"}


def hyperparameters(env_id: str, overrides: dict | None = None) -> tuple[dict, str]:
    """The settings `DQN(...)` gets and where they come from (baselines.sb3_overrides replace single keys)."""
    if env_id in RL_ZOO:
        params, source = dict(RL_ZOO[env_id]), f"{RL_ZOO_SOURCE} ({env_id})"
    else:
        params = dict(RL_ZOO[DEFAULT_ENV])
        source = f"{RL_ZOO_SOURCE} ({DEFAULT_ENV}: RL Zoo has no entry for {env_id})"
    overrides = {k: (int(v) if k in INT_KEYS else float(v)) for k, v in (overrides or {}).items()}
    if overrides:
        params.update(overrides)
        source += f", with baselines.sb3_overrides {sorted(overrides)}"
    return params, source


def q_net_weights(model) -> Weights:
    """SB3's `q_net.q_net` Sequential (Linear, ReLU, Linear, ReLU, Linear) as our QNetwork's `net.{i}` keys."""
    state = model.q_net.state_dict()
    return {"net." + k[len("q_net."):]: v.detach().cpu().numpy().astype(np.float32, copy=True)
            for k, v in state.items() if k.startswith("q_net.")}


def replay_contents(rb) -> Transitions:
    """SB3's replay buffer (one env) in our layout, oldest first (the arm's training data, for coverage plots)."""
    n = rb.buffer_size if rb.full else rb.pos
    order = (np.arange(n) + rb.pos) % rb.buffer_size if rb.full else np.arange(n)
    done = rb.dones[order, 0].astype(bool)
    timeout = rb.timeouts[order, 0].astype(bool) if rb.handle_timeout_termination else np.zeros(n, bool)
    ids = np.arange(n, dtype=np.int64)
    return Transitions(obs=rb.observations[order, 0].reshape(n, -1).astype(np.float32),
                       action=rb.actions[order, 0].reshape(n).astype(np.int64),
                       reward=rb.rewards[order, 0].astype(np.float32), next_obs=rb.next_observations[order, 0]
                       .reshape(n, -1).astype(np.float32), terminated=done & ~timeout, truncated=done & timeout,
                       weights_version=np.zeros(n, np.int32), node=ids + 1, parent=ids)


def budget(cfg) -> int:
    return cfg.baselines.dqn_env_steps or cfg.tree.n_samples


def evaluation_marks(cfg, total: int) -> list[int]:
    """Env steps of the snapshots after step 0: as many as the dqn arm makes (one per learner.eval_every
    updates) unless baselines.sb3_evaluations says, spread evenly over the budget, the last at the budget."""
    n = cfg.baselines.sb3_evaluations or -(-cfg.learner.updates // cfg.learner.eval_every)
    n = max(1, min(n, total))
    return sorted({total * i // n for i in range(1, n + 1)})


def sb3_seed(ctx) -> int:
    # a stream of its own (Seeds.sb3); below eval.seed_base so SB3's first reset seed is a training seed
    return int(ctx.seeds.sb3.generate_state(1)[0]) % max(ctx.cfg.eval.seed_base, 1)


def run_arm(ctx) -> ArmResult:
    """`registry.ARMS` entry: SB3 DQN on the standard env, snapshots logged to ctx's recorder."""
    import gymnasium as gym
    import stable_baselines3
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    class LoggedDQN(DQN):
        """SB3's DQN, keeping the mean TD loss of its last train() (its logger clears it at each dump)."""

        last_loss: float | None = None

        def train(self, gradient_steps: int, batch_size: int = 100) -> None:
            super().train(gradient_steps, batch_size)
            loss = self.logger.name_to_value.get("train/loss")
            self.last_loss = None if loss is None else float(loss)

    cfg = ctx.cfg
    total = budget(cfg)
    params, source = hyperparameters(cfg.env.id, cfg.baselines.sb3_overrides)
    marks = evaluation_marks(cfg, total)
    # SB3's q_net is ReLU; our evaluator takes the activation from network.activation
    evaluator = ctx.evaluator if ctx.evaluator.activation == "relu" else Evaluator(
        env_cfg=cfg.env, eval_cfg=cfg.eval, activation="relu")
    seed = sb3_seed(ctx)
    t0 = time.perf_counter()
    rows: list[dict] = []

    def evaluate(model, env_steps: int) -> None:
        row = {"arm": "sb3_dqn", "phase": "train", "updates": int(model._n_updates), "env_steps": env_steps,
               "wall_s": round(time.perf_counter() - t0, 3)}
        row.update(evaluator(q_net_weights(model)))
        if model.last_loss is not None:
            row["learner/td_loss"] = model.last_loss
        row["sb3/exploration_rate"] = float(model.exploration_rate)
        rows.append(row)
        if ctx.recorder is not None:
            ctx.recorder.log(row)

    class Snapshots(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next = 0

        def _on_step(self) -> bool:
            steps = self.num_timesteps
            if steps >= total:
                # inside a train_freq block: stop here (exact count); on a block boundary learn() stops itself
                return steps % int(params["train_freq"]) == 0
            if self.next < len(marks) and steps >= marks[self.next]:
                evaluate(self.model, steps)
                self.next += 1
            return True

    # SB3 seeds Python's, NumPy's and torch's global generators: keep them for the arms that follow
    states = random.getstate(), np.random.get_state(), torch.random.get_rng_state()
    threads = torch.get_num_threads()
    try:
        env = _standard_env(cfg.env.id)
        model = LoggedDQN("MlpPolicy", env, policy_kwargs={"net_arch": list(NET_ARCH)}, seed=seed, device="cpu",
                    verbose=0, **params)
        evaluate(model, 0)
        model.learn(total_timesteps=total, callback=Snapshots(), progress_bar=False)
        sampled = int(model.num_timesteps)
        evaluate(model, sampled)
        buffer = replay_contents(model.replay_buffer)
        env.close()
    finally:
        random.setstate(states[0])
        np.random.set_state(states[1])
        torch.random.set_rng_state(states[2])
        torch.set_num_threads(threads)
    if evaluator is not ctx.evaluator:
        ctx.evaluator.env_steps += evaluator.env_steps
    not_applied = [f"env.{k}={getattr(cfg.env, k)!r}" for k in ("reward_shaping", "max_episode_steps")
                   if getattr(cfg.env, k) not in (None, "none")]
    return ArmResult(rows=rows, env_steps_by_phase={"sb3_sampled": sampled}, updates=int(model._n_updates),
                     wall_s=time.perf_counter() - t0,
                     extra={"buffer": buffer, "sb3": {"hyperparameters": {**params, "net_arch": list(NET_ARCH), "policy": "MlpPolicy"},
                                    "source": source, "version": stable_baselines3.__version__, "seed": seed,
                                    "evaluations": len(marks), "not_applied": not_applied}})


GYMNASIUM_AS_IS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0")


def _standard_env(env_id: str):
    """The env SB3 trains on: Gymnasium's own for the classic envs (as RL Zoo runs them); any other env through
    its adapter (AdapterEnv: Gymnasium's rewards, termination and time limit, and the observation our
    evaluator scores the q_net on, e.g. MiniGrid fully observed instead of its partial dict view)."""
    import gymnasium as gym

    if env_id in GYMNASIUM_AS_IS:
        return gym.make(env_id)
    from rrt_ray.envs.gym_env import AdapterEnv

    return AdapterEnv(env_id)
