"""RLlib's DQN as its users run it: the tuned example's settings (arm `rllib_dqn`, baselines.rllib_settings
`tuned_example`, the default), scored by our evaluator at our env-step budget.

    TUNED_EXAMPLE                the settings of Ray's rllib/tuned_examples/dqn/cartpole_dqn.py
    tuned_example_for(env_id)    (settings, source): RLlib has a DQN tuned example for CartPole only
    tuned_config(cfg)            the DQNConfig: those settings, RLlib's defaults for the rest, the standard env
    run_tuned(cfg, ...)          train until the env-step budget; a row at every evaluation mark

The tuned example's network is dueling (a tanh encoder, relu heads); `weights.dueling_to_qnetwork`
folds it into one plain MLP, which our evaluator scores with one activation per hidden layer.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from typing import Callable, Optional

import numpy as np
import torch

from rrt_ray.arms.context import ArmResult
from rrt_ray.arms.rllib.baseline import NEVER, Plan, not_replicated, train_and_evaluate
from rrt_ray.arms.rllib.env import rllib_env
from rrt_ray.arms.rllib.weights import MODULE_ID, dueling_to_qnetwork, module_q_values, replay_contents, seed_replay
from rrt_ray.config import Config, EnvConfig
from rrt_ray.distributed.ray_start import start_ray
from rrt_ray.envs import make_env
from rrt_ray.errors import DivergenceError
from rrt_ray.evaluation.evaluate import Evaluator
from rrt_ray.learner.numpy_q import NumpyQ

SOURCE = "ray-project/ray rllib/tuned_examples/dqn/cartpole_dqn.py (the version importing ray.rllib.examples.utils, as Ray 2.61)"
TUNED_EXAMPLE = {  # .training(...) and .rl_module(...) of that file; everything else is DQNConfig's default
    "lr": 0.0005,  # 0.0005 * (num_learners or 1) ** 0.5, with 0 learners
    "train_batch_size_per_learner": 32,
    "replay_buffer_config": {"type": "PrioritizedEpisodeReplayBuffer", "capacity": 50_000, "alpha": 0.6, "beta": 0.4},
    "n_step": (2, 5),
    "double_q": True,
    "dueling": True,
    "epsilon": [(0, 1.0), (10_000, 0.02)],
    "model_config": {"fcnet_hiddens": [256], "fcnet_activation": "tanh", "fcnet_bias_initializer": "zeros_",
                     "head_fcnet_hiddens": [256], "head_fcnet_bias_initializer": "zeros_"},
}
ACTIVATIONS = ("tanh", "relu")
"""the folded network's hidden layers: the tanh encoder, then the heads (head_fcnet_activation's default relu)"""


def tuned_example_for(env_id: str) -> tuple[dict, str]:
    """RLlib's DQN tuned examples (rllib/tuned_examples/dqn/) cover CartPole (and Atari, Pong, stateless and
    multi-agent CartPole, FrozenLake); any other env gets the CartPole one, and the source says so."""
    if env_id == "CartPole-v1":
        return TUNED_EXAMPLE, SOURCE
    return TUNED_EXAMPLE, f"{SOURCE}; RLlib has no DQN tuned example for {env_id}, so CartPole's is used"


def budget_steps(cfg: Config) -> int:
    return cfg.baselines.dqn_env_steps or cfg.tree.n_samples


def iteration_steps(total: int, fragment: int, evaluations: int) -> int:
    """Env steps per algo.train() (one row each): a multiple of the fragment that divides the budget, near
    budget / evaluations, so the budget is met exactly (it must itself be a multiple of the fragment)."""
    for k in range(max(1, total // max(evaluations, 1) // fragment), 0, -1):
        if total % (k * fragment) == 0:
            return k * fragment
    return fragment


def tuned_config(cfg: Config, *, per_iteration: int):
    from ray.rllib.algorithms.dqn import DQNConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    settings, _ = tuned_example_for(cfg.env.id)
    env, env_config = rllib_env(cfg.model_copy(update={"env": EnvConfig(id=cfg.env.id)}))  # the standard env
    training = {k: v for k, v in settings.items() if k != "model_config"}
    return (
        DQNConfig()
        .environment(env=env, env_config=env_config)
        .env_runners(num_env_runners=0, num_envs_per_env_runner=1)  # inline, as our arms (fragment stays auto)
        .learners(num_learners=0)
        .training(**training)
        .rl_module(model_config=DefaultModelConfig(**settings["model_config"]))
        # how often a row is taken, not how DQN learns: training_step is the same whatever the iteration length
        .reporting(min_sample_timesteps_per_iteration=per_iteration, min_time_s_per_iteration=0)
        .debugging(seed=cfg.run.seed)
    )


def folded_weights(algo):
    return dueling_to_qnetwork(algo.learner_group.get_weights(module_ids=[MODULE_ID])[MODULE_ID])


def mapping_error(module, weights, obs_dim: int, activation=ACTIVATIONS, n: int = 256, seed: int = 0) -> float:
    """Max |Q_rlmodule(o) - Q_folded(o)| / max(1, max |Q|) over random observations."""
    obs = (np.random.default_rng(seed).normal(size=(n, obs_dim)) * 2.0).astype(np.float32)
    q_rl = module_q_values(module, obs)
    err = np.abs(q_rl - NumpyQ(weights, activation)(obs)).max()
    return float(err / max(1.0, float(np.abs(q_rl).max())))


def run_tuned(cfg: Config, on_eval: Optional[Callable[[dict], None]] = None, *, evaluator: Evaluator | None = None,
              on_divergence: Optional[Callable[[DivergenceError], None]] = None) -> ArmResult:
    """Arm `rllib_dqn` with RLlib's tuned-example settings: RLlib's own initial weights, network, replay and
    schedule; our env-step budget, evaluator (its activations per layer) and validation selection."""
    start_ray()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    settings, source = tuned_example_for(cfg.env.id)
    total = budget_steps(cfg)
    evaluations = -(-cfg.learner.updates // cfg.learner.eval_every)  # as many rows as our dqn arm makes
    probe_cfg = tuned_config(cfg, per_iteration=1)
    fragment = probe_cfg.get_rollout_fragment_length()  # "auto" = n_step's upper end
    per_iteration = iteration_steps(total, fragment, evaluations)
    obs_dim = make_env(cfg.env).obs_dim
    algo = tuned_config(cfg, per_iteration=per_iteration).build_algo()
    scorer = Evaluator(env_cfg=cfg.env, eval_cfg=cfg.eval, activation=ACTIVATIONS)
    learns_after = algo.config.num_steps_sampled_before_learning_starts
    # one training_step: `fragment` env steps, then one update (training_intensity None)
    plan = Plan(total_env_steps=total, learning_starts=learns_after, updates=NEVER, fragment=fragment,
                updates_per_step=1, target_period_env_steps=algo.config.target_network_update_freq)
    try:
        seed_replay(algo, cfg)  # the replay's draws from our minibatch stream, not an unseeded generator
        map_err = mapping_error(algo.get_module(MODULE_ID), folded_weights(algo), obs_dim)
        # a row per algo.train() (per_iteration env steps): our eval_every counts our updates, not RLlib's
        rows, env_steps, updates = train_and_evaluate(algo, cfg, plan, "rllib_dqn", on_eval, scorer, on_divergence,
                                                      weights=folded_weights, every_env_steps=per_iteration)
        map_err = max(map_err, mapping_error(algo.get_module(MODULE_ID), folded_weights(algo), obs_dim))
        buffer = replay_contents(algo.local_replay_buffer)
    finally:
        algo.stop()
    if evaluator is not None:
        evaluator.env_steps += scorer.env_steps
    env_not_applied = [f"env.{k}={getattr(cfg.env, k)!r} (RLlib's users run the standard env)"
                       for k in ("reward_shaping", "max_episode_steps") if getattr(cfg.env, k) not in (None, "none")]
    return ArmResult(rows=rows, env_steps_by_phase={"rllib_sampled": env_steps}, updates=updates,
                     wall_s=time.perf_counter() - t0,
                     extra={"buffer": buffer, "rllib": {
                         "settings": "tuned_example", "source": source,
                         "tuned_example": {k: (list(v) if isinstance(v, tuple) else v) for k, v in settings.items()},
                         "rllib_defaults": {"gamma": algo.config.gamma, "target_network_update_freq":
                                            algo.config.target_network_update_freq,
                                            "num_steps_sampled_before_learning_starts": learns_after,
                                            "td_error_loss_fn": algo.config.td_error_loss_fn,
                                            "grad_clip": algo.config.grad_clip, "rollout_fragment_length": fragment,
                                            "training_intensity": algo.config.training_intensity},
                         "plan": asdict(plan) | {"updates": None, "env_steps_per_row": per_iteration},
                         "q_mapping_rel_err": map_err,
                         "not_replicated": not_replicated(cfg) + env_not_applied}})


def run_arm(ctx) -> ArmResult:
    """`registry.ARMS`-style entry (baselines.rllib_settings `tuned_example`)."""
    return run_tuned(ctx.cfg, on_eval=ctx.recorder.log if ctx.recorder is not None else None,
                     evaluator=ctx.evaluator, on_divergence=lambda err: ctx.warn_divergence("rllib_dqn:train", err))
