"""RLlib's own DQN configured as our `dqn` arm (arm `rllib_dqn` with baselines.rllib_settings `ours`; the
default `tuned_example` is in tuned.py), scored by our evaluator.

    to_rllib(cfg)            our Config -> ray.rllib DQNConfig (the table is in docs/rllib.md)
    field_mapping(cfg, rl)   each mapped field as (ours, in RLlib units) vs (read back from RLlib)
    run_rllib_dqn(cfg, ...)  train until the env-step budget or the update count is spent, and
                             every learner.eval_every updates score the RLModule's weights with
                             `rrt_ray.evaluation.evaluate.Evaluator`

RLlib counts in sampled env steps where we count gradient updates; `Plan` does the conversion.
Weights are mapped in `weights.py` and the env is built in `env.py`; they, this module, `tuned.py`
and `rrt.py` alone import RLlib.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from fractions import Fraction
from typing import Callable, Optional

import numpy as np
import torch

from rrt_ray.arms.context import ArmResult
from rrt_ray.arms.rllib.weights import (MODULE_ID, initial_weights, learner_weights, load_weights, q_mapping_error,
                                        replay_contents, seed_replay)
from rrt_ray.arms.rllib.env import PublicCodeShaping, rllib_env as _env  # noqa: F401 (tests use rb.*)
from rrt_ray.config import Config, ConfigError
from rrt_ray.distributed.ray_start import start_ray
from rrt_ray.envs import make_env
from rrt_ray.errors import DivergenceError
from rrt_ray.evaluation.evaluate import Evaluator
from rrt_ray.learner.dqn import divergence

NEVER = 10**9  # an evaluation_interval (in iterations) that is never reached
MAX_FRAGMENT = 32
"""most env steps one training_step samples before its burst of updates (see `Plan`)"""


# -- the budget in RLlib's units -------------------------------------------------------------------
@dataclass(frozen=True)
class Plan:
    """Our budget (env steps, learning starts, updates) as RLlib's per-training_step ratio.

    One `DQN.training_step` samples `fragment` env steps, then, once more than `learning_starts`
    steps are in, runs `updates_per_step` updates. updates_per_step / fragment is
    updates / (total_env_steps - learning_starts) exactly when that fraction has a denominator
    of at most MAX_FRAGMENT, else its nearest such fraction.
    """

    total_env_steps: int
    learning_starts: int
    updates: int
    fragment: int
    updates_per_step: int
    target_period_env_steps: int
    """learner.target_update_every updates, in env steps"""

    @classmethod
    def make(cls, *, total_env_steps: int, learning_starts: int, updates: int, target_update_every: int) -> "Plan":
        span = total_env_steps - learning_starts
        if span < 1:
            raise ConfigError(f"baselines.dqn_learning_starts={learning_starts}: must be below the env-step "
                              f"budget ({total_env_steps})")
        ratio = Fraction(updates, span).limit_denominator(MAX_FRAGMENT) or Fraction(1, MAX_FRAGMENT)
        p, q = ratio.numerator, ratio.denominator
        return cls(total_env_steps=total_env_steps, learning_starts=learning_starts, updates=updates,
                   fragment=q, updates_per_step=p,
                   target_period_env_steps=max(1, round(target_update_every * span / updates)))

    def training_intensity(self, batch_size: int) -> float:
        # calculate_rr_weights: native_ratio = batch / (fragment * num_envs * max(num_env_runners + 1, 1)),
        # and updates per training_step = round(intensity / native_ratio); we use 1 env, 0 env runners.
        return self.updates_per_step * batch_size / self.fragment


def dqn_plan(cfg: Config) -> Plan:
    b = cfg.baselines
    return Plan.make(total_env_steps=b.dqn_env_steps or cfg.tree.n_samples, learning_starts=b.dqn_learning_starts,
                     updates=cfg.learner.updates, target_update_every=cfg.learner.target_update_every)


def epsilon_schedule(cfg: Config, total_env_steps: int) -> list[tuple[float, float]]:
    """protocol.epsilon_at as RLlib's piecewise-linear schedule over sampled env steps."""
    b = cfg.baselines
    return [(0, b.epsilon_start), (max(b.epsilon_fraction * total_env_steps, 1.0), b.epsilon_end)]


# -- the config ------------------------------------------------------------------------------------
def rllib_dqn_config(cfg: Config, plan: Plan, *, buffer_capacity: int, epsilon, rllib_eval_episodes: int = 0):
    """The DQNConfig both RLlib arms share; `to_rllib` and `rrt.to_rllib_rrt` fill in the rest."""
    from ray.rllib.algorithms.dqn import DQNConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    L, n = cfg.learner, cfg.network
    env, env_config = _env(cfg)
    rl = (
        DQNConfig()
        .environment(env=env, env_config=env_config)
        .env_runners(num_env_runners=0, num_envs_per_env_runner=1, rollout_fragment_length=plan.fragment)
        .learners(num_learners=0)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(n.hidden), fcnet_activation=n.activation,
                                                   head_fcnet_hiddens=[]))
        .training(lr=L.lr, gamma=L.gamma, train_batch_size_per_learner=L.batch_size,
                  double_q=L.double_q, dueling=False, n_step=1, num_atoms=1, noisy=False,
                  td_error_loss_fn=L.loss, grad_clip=L.grad_clip, grad_clip_by="global_norm",
                  replay_buffer_config={"type": "EpisodeReplayBuffer", "capacity": buffer_capacity},
                  target_network_update_freq=plan.target_period_env_steps, tau=1.0,
                  # RLlib trains once `sampled >= this`; ours only after more than L steps
                  num_steps_sampled_before_learning_starts=plan.learning_starts + 1 if plan.learning_starts else 0,
                  epsilon=epsilon, training_intensity=plan.training_intensity(L.batch_size))
        # one training_step per algo.train(): exact stop, exact epsilon clock, an eval check after each
        .reporting(min_sample_timesteps_per_iteration=plan.fragment, min_time_s_per_iteration=0)
        .debugging(seed=cfg.run.seed)
    )
    if rllib_eval_episodes:
        # an eval runner group that never runs by itself: train_and_evaluate calls algo.evaluate() per row
        rl = rl.evaluation(evaluation_interval=NEVER, evaluation_duration=rllib_eval_episodes,
                           evaluation_duration_unit="episodes", evaluation_num_env_runners=0,
                           evaluation_config=DQNConfig.overrides(explore=False))
    return rl


def to_rllib(cfg: Config, *, rllib_eval_episodes: int = 0):
    """RLlib's DQN set up as our `dqn` arm (uniform replay, epsilon-greedy, no dueling, 1-step)."""
    plan = dqn_plan(cfg)
    rl = rllib_dqn_config(cfg, plan, buffer_capacity=cfg.baselines.dqn_buffer_capacity,
                          epsilon=epsilon_schedule(cfg, plan.total_env_steps), rllib_eval_episodes=rllib_eval_episodes)
    return rl


def field_mapping(cfg: Config, rl, plan: Plan | None = None, *, buffer_capacity: int | None = None,
                  epsilon="dqn") -> dict[str, tuple]:
    """{our field: (our value in RLlib's units, the value read back from `rl`)}: a DQNConfig or algo.config."""
    plan = plan or dqn_plan(cfg)
    L, n = cfg.learner, cfg.network
    env, env_config = _env(cfg)
    mc = rl.model_config
    span = plan.total_env_steps - plan.learning_starts
    updates_per_step = round(rl.training_intensity * rl.get_rollout_fragment_length() / rl.total_train_batch_size)
    return {
        "network.hidden": (list(n.hidden), list(mc["fcnet_hiddens"])),
        "network.activation": (n.activation, mc["fcnet_activation"]),
        "network (output layer only)": ([], list(mc["head_fcnet_hiddens"])),
        "learner.lr": (L.lr, rl.lr),
        "learner.gamma": (L.gamma, rl.gamma),
        "learner.batch_size": (L.batch_size, rl.total_train_batch_size),
        "learner.target_update_every": (max(1, round(L.target_update_every * span / L.updates)),
                                        rl.target_network_update_freq),
        "(hard target copy)": (1.0, rl.tau),
        "learner.loss": (L.loss, rl.td_error_loss_fn),
        "learner.double_q": (L.double_q, rl.double_q),
        "learner.grad_clip": (L.grad_clip, rl.grad_clip),
        "(no dueling)": (False, rl.dueling),
        "(1-step)": (1, rl.n_step),
        "(uniform replay)": ("EpisodeReplayBuffer", rl.replay_buffer_config["type"]),
        "baselines.dqn_buffer_capacity": (buffer_capacity or cfg.baselines.dqn_buffer_capacity,
                                          rl.replay_buffer_config["capacity"]),
        "baselines.epsilon_*": (epsilon_schedule(cfg, plan.total_env_steps) if epsilon == "dqn" else epsilon,
                                [tuple(p) for p in rl.epsilon] if isinstance(rl.epsilon, list) else rl.epsilon),
        "baselines.dqn_learning_starts": (plan.learning_starts + 1 if plan.learning_starts else 0,
                                          rl.num_steps_sampled_before_learning_starts),
        "learner.updates (per sampled step)": (Fraction(L.updates, span).limit_denominator(MAX_FRAGMENT)
                                               or Fraction(1, MAX_FRAGMENT),
                                               Fraction(updates_per_step, rl.get_rollout_fragment_length())),
        "(one training_step per iteration)": (plan.fragment, rl.min_sample_timesteps_per_iteration),
        "(inline: 0 env runners)": (0, rl.num_env_runners),
        "run.seed": (cfg.run.seed, rl.seed),
        "env.id": (env, rl.env),
        "env.max_episode_steps": (env_config.get("max_episode_steps"), dict(rl.env_config).get("max_episode_steps")),
    }


# -- the shared loop -------------------------------------------------------------------------------
def _get(d: dict, *keys, default=None):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def train_and_evaluate(algo, cfg: Config, plan: Plan, arm: str, on_eval: Optional[Callable[[dict], None]],
                       evaluator: Evaluator | None = None,
                       on_divergence: Optional[Callable[[DivergenceError], None]] = None, *,
                       weights: Callable = learner_weights, every_env_steps: int | None = None,
                       keep: Optional[Callable[[dict, dict], None]] = None) -> tuple[list[dict], int, int]:
    """`algo.train()` until the env-step budget or the updates are spent; evaluate at each eval_every mark.

    One `algo.train()` is one training_step (`fragment` env steps, then `updates_per_step` updates),
    so a row comes right after the training_step in which the update count reaches a multiple of
    learner.eval_every, and after the last one. Returns (rows, env steps sampled, updates).
    RLlib's TD loss and mean Q of each training_step are checked as our learner checks its own
    (`learner.divergence`): with learner.on_divergence stop a divergence raises DivergenceError (the arm
    ends there), with warn the first one goes to `on_divergence` and training goes on.
    `weights(algo)` gives the weights the evaluator scores; with `every_env_steps` a row comes at each
    multiple of that many sampled env steps instead of each learner.eval_every updates.
    keep(row, weights): each row with the weights it scored, in our layout (Context.keep: the policy file).
    """
    evaluator = evaluator or Evaluator(env_cfg=cfg.env, eval_cfg=cfg.eval, activation=cfg.network.activation)
    rllib_eval = algo.config.evaluation_interval == NEVER
    batch, every = algo.config.total_train_batch_size, cfg.learner.eval_every  # ours, or the tuned example's
    t0 = time.perf_counter()
    rows: list[dict] = []
    latest: dict[str, float] = {}  # RLlib's figures, kept from the iteration that last reported them

    def evaluate(updates: int, env_steps: int) -> None:
        row = {"arm": arm, "phase": "train", "updates": updates, "env_steps": env_steps,
               "wall_s": round(time.perf_counter() - t0, 3)}
        scored = weights(algo)
        row.update(evaluator(scored))
        if rllib_eval:
            value = _get(algo.evaluate(), "env_runners", "episode_return_mean")
            if value is not None and np.isfinite(value):
                row["rllib/episode_return_mean"] = float(value)
        if updates:
            row.update(latest)
        rows.append(row)
        if keep is not None:
            keep(row, scored)
        if on_eval is not None:
            on_eval(row)

    evaluate(0, 0)
    env_steps = updates = 0
    mark, env_mark = every, every_env_steps
    warned = False
    while env_steps < plan.total_env_steps and updates < plan.updates:
        result = algo.train()
        env_steps = int(_get(result, "env_runners", "num_env_steps_sampled_lifetime", default=0))
        trained = _get(result, "learners", "__all_modules__", "num_module_steps_trained_lifetime", default=0)
        updates = int(round(float(trained) / batch))
        learned = {}
        for key, path in (("learner/td_loss", ("learners", MODULE_ID, "qf_loss")),
                          ("learner/q_mean", ("learners", MODULE_ID, "qf_mean")),
                          ("rllib/train_episode_return_mean", ("env_runners", "episode_return_mean"))):
            value = _get(result, *path)
            if value is not None and key.startswith("learner/"):
                learned[key] = float(value)
            if value is not None and np.isfinite(value):
                latest[key] = float(value)
        err = divergence(updates, learned, cfg.learner.divergence_limit) if not warned else None
        if err is not None:
            err.arm = arm
            if cfg.learner.on_divergence == "stop":
                raise err
            warned = True
            if on_divergence is not None:
                on_divergence(err)
        due = updates >= mark if env_mark is None else env_steps >= env_mark
        if due or env_steps >= plan.total_env_steps or updates >= plan.updates:
            evaluate(updates, env_steps)
            mark = (updates // every + 1) * every
            if env_mark is not None:
                env_mark = (env_steps // every_env_steps + 1) * every_env_steps
    return rows, env_steps, updates


def run_rllib_dqn(cfg: Config, on_eval: Optional[Callable[[dict], None]] = None, *,
                  rllib_eval_episodes: int = 0, evaluator: Evaluator | None = None,
                  on_divergence: Optional[Callable[[DivergenceError], None]] = None,
                  keep: Optional[Callable[[dict, dict], None]] = None) -> ArmResult:
    """Arm `rllib_dqn` (rllib_settings `ours`): RLlib's DQN with our dqn arm's settings and initial weights.

    rllib_eval_episodes > 0 also runs RLlib's own greedy evaluation each iteration (reported as
    `rllib/episode_return_mean`; it costs that many extra episodes per row).
    """
    start_ray()
    torch.set_num_threads(1)  # as arms.context.Context: the driver shares the cores
    t0 = time.perf_counter()
    plan = dqn_plan(cfg)
    probe = make_env(cfg.env)
    algo = to_rllib(cfg, rllib_eval_episodes=rllib_eval_episodes).build_algo()
    try:
        load_weights(algo, initial_weights(cfg, probe.obs_dim, probe.n_actions))
        seed_replay(algo, cfg)
        map_err = q_mapping_error(algo.get_module(MODULE_ID), learner_weights(algo), cfg, probe.obs_dim)
        checked = {k: v for k, v in field_mapping(cfg, algo.config).items() if v[0] != v[1]}
        rows, env_steps, updates = train_and_evaluate(algo, cfg, plan, "rllib_dqn", on_eval, evaluator, on_divergence,
                                                      keep=keep)
        map_err = max(map_err, q_mapping_error(algo.get_module(MODULE_ID), learner_weights(algo), cfg, probe.obs_dim))
        buffer = replay_contents(algo.local_replay_buffer)
    finally:
        algo.stop()
    return ArmResult(rows=rows, env_steps_by_phase={"rllib_sampled": env_steps}, updates=updates,
                     wall_s=time.perf_counter() - t0,
                     extra={"buffer": buffer, "rllib": {"settings": "ours", "plan": asdict(plan),
                                                        "q_mapping_rel_err": map_err,
                                                        "config_mismatches": {k: [str(a), str(b)] for k, (a, b)
                                                                              in checked.items()},
                                                        "not_replicated": not_replicated(cfg)}})


def not_replicated(cfg: Config) -> list[str]:
    """Our learner and network options, set away from their defaults, that RLlib's DQN has no counterpart for."""
    from rrt_ray.config import LearnerConfig, NetworkConfig

    default = LearnerConfig()
    names = ("target", "clip_targets", "tree_leaf")
    out = [f"learner.{k}={getattr(cfg.learner, k)!r}" for k in names if getattr(cfg.learner, k) != getattr(default, k)]
    if cfg.network.input_norm != NetworkConfig().input_norm:
        out.append(f"network.input_norm={cfg.network.input_norm!r}")
    return out


def run_arm(ctx) -> ArmResult:
    """`registry.ARMS`-style entry (baselines.rllib_settings `ours`): a `context.Context` in, rows logged to
    its recorder and evaluator."""
    return run_rllib_dqn(ctx.cfg, on_eval=ctx.recorder.log if ctx.recorder is not None else None,
                         evaluator=ctx.evaluator, on_divergence=lambda err: ctx.warn_divergence("rllib_dqn:train", err),
                         keep=ctx.keep)
