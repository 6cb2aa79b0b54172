"""Arm `rllib_rrt`: RLlib's own DQN trained on our forest's transitions.

`RRTEnvRunner` replaces RLlib's sampler: its `sample()` grows the forest with the current
RLModule weights (`rrt_ray.explorer.Explorer`) and hands DQN the new transitions as
`SingleAgentEpisode` chunks, one episode id per rollout chain:

* a rollout from the nearest node (up to tree.rollout_k steps) is one chain; a branch that
  starts at an already-expanded node gets a NEW episode id;
* a chain still running at the end of a `sample()` call goes out as a chunk and continues
  under the same id next call (the replay buffer concatenates chunks by id);
* a chain cut after K steps and the env's time limit are `truncated` (DQN bootstraps);
  a real end is `terminated` (DQN does not).

The forest is re-embedded with new weights every explorer.sync_every updates (as in online mode).
Evaluation (ours, and RLlib's when asked for) runs the stock `SingleAgentEnvRunner`.
"""

from __future__ import annotations

import time
import uuid
from dataclasses import asdict
from typing import Callable, Optional

import numpy as np
import torch
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.env.single_agent_episode import SingleAgentEpisode
from ray.rllib.utils.metrics import WEIGHTS_SEQ_NO

from rrt_ray.arms.rllib import baseline as rb
from rrt_ray.arms.rllib import weights as rw
from rrt_ray.arms.context import ArmResult, Seeds
from rrt_ray.config import Config
from rrt_ray.distributed.ray_start import start_ray
from rrt_ray.envs import get_spec, make_env
from rrt_ray.explorer import Explorer


class RRTEnvRunner(SingleAgentEnvRunner):
    """An EnvRunner whose samples are forest transitions. Built by `rrt_env_runner_cls(cfg)`."""

    rrt_config: Config | None = None  # set on the subclass that rrt_env_runner_cls makes

    def __init__(self, *, config, **kwargs):
        super().__init__(config=config, **kwargs)  # builds the (unused) env for spaces, and the module
        if self.rrt_config is None:
            raise TypeError("use rrt_env_runner_cls(cfg), which binds our Config to the runner class")
        self.explorer: Explorer | None = None  # built on the first sample(), from the synced weights
        self._synced_seq_no = -1
        self.open_chains: dict[int, tuple[str, int]] = {}  # last node of an unfinished chain -> (episode id, steps)
        self.chains_done = 0
        self.transitions_sent = 0

    # -- weights -----------------------------------------------------------------------------
    def _module_weights(self):
        return rw.rlmodule_to_qnetwork(self.module.get_state())

    def _sync_explorer(self) -> None:
        cfg = self.rrt_config
        if self.explorer is None:
            seed = Seeds.from_root(cfg.run.seed).tree.spawn(1)[0]  # the same stream as the rrt arm's first explorer
            self.explorer = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=seed, weights=self._module_weights(),
                                     version=self._weights_seq_no, activation=cfg.network.activation,
                                     reset_seed_limit=cfg.eval.seed_base,
                                     goal_on_termination=get_spec(cfg.env.id).goal_on_termination)
            self._synced_seq_no = self._weights_seq_no
        elif self._weights_seq_no - self._synced_seq_no >= cfg.explorer.sync_every:
            self.explorer.set_weights(self._weights_seq_no, self._module_weights())
            self._synced_seq_no = self._weights_seq_no

    # -- sampling ----------------------------------------------------------------------------
    def sample(self, *, num_timesteps: int | None = None, num_episodes: int | None = None, explore=None,
               random_actions: bool = False, force_reset: bool = False) -> list[SingleAgentEpisode]:
        if num_episodes is not None:
            raise ValueError("RRTEnvRunner samples timesteps (forest transitions), not episodes")
        n = num_timesteps or self.config.get_rollout_fragment_length(self.worker_index) * self.num_envs
        self._sync_explorer()
        forest = self.explorer.forest
        first = forest.n_nodes
        self.explorer.grow(n)
        idx = np.arange(first, forest.n_nodes)
        idx = idx[forest.parent[idx] >= 0]  # new roots are nodes, not transitions
        episodes, done = self._chains(idx)
        self.transitions_sent += len(idx)
        self._increase_sampled_metrics(len(idx), done)  # drives learning starts, target updates, iterations
        return [e.to_numpy() for e in episodes] if self.episodes_to_numpy else episodes

    def _chains(self, idx: np.ndarray) -> tuple[list[SingleAgentEpisode], int]:
        """Group new transitions (child nodes `idx`, in growth order) into chain chunks."""
        f, K = self.explorer.forest, self.rrt_config.tree.rollout_k
        chunks: dict[str, dict] = {}
        done = 0
        for c in idx.tolist():
            p = int(f.parent[c])
            eid, t = self.open_chains.pop(p, (None, 0))
            if eid is None:  # a new branch: a new episode
                eid = uuid.uuid4().hex
            ch = chunks.get(eid)
            if ch is None:
                ch = chunks[eid] = {"t0": t, "obs": [f.obs[p].copy()], "act": [], "rew": [], "ver": [],
                                    "term": False, "trunc": False}
            ch["obs"].append(f.obs[c].copy())
            ch["act"].append(int(f.action[c]))
            ch["rew"].append(float(f.reward[c]))
            ch["ver"].append(int(f.version[c]))
            t += 1
            if f.terminated[c]:
                ch["term"] = True
            elif f.truncated[c] or t >= K:  # time limit, or the K-step cut: both bootstrap
                ch["trunc"] = True
            else:
                self.open_chains[c] = (eid, t)
                continue
            done += 1
        self.chains_done += done
        episodes = [
            SingleAgentEpisode(
                id_=eid, observations=ch["obs"], actions=ch["act"], rewards=ch["rew"],
                extra_model_outputs={WEIGHTS_SEQ_NO: ch["ver"]}, terminated=ch["term"], truncated=ch["trunc"],
                t_started=ch["t0"], len_lookback_buffer=0,
                observation_space=self.env.single_observation_space, action_space=self.env.single_action_space)
            for eid, ch in chunks.items()
        ]
        return episodes, done

    def get_metrics(self):
        if self.explorer is not None:
            for key, value in self.explorer.stats().items():
                self.metrics.log_value(key, value, reduce="item")
            self.metrics.log_value("tree/chains_done", self.chains_done, reduce="item")
        return super().get_metrics()


def rrt_env_runner_cls(cfg: Config) -> type[RRTEnvRunner]:
    """An `RRTEnvRunner` subclass carrying `cfg` (RLlib builds runners from a class and its own config)."""
    return type("BoundRRTEnvRunner", (RRTEnvRunner,), {"rrt_config": cfg, "__module__": __name__})


def rrt_plan(cfg: Config) -> rb.Plan:
    """The forest's N transitions are the env-step budget; learner.updates spread over them from the start."""
    return rb.Plan.make(total_env_steps=cfg.tree.n_samples, learning_starts=0, updates=cfg.learner.updates,
                        target_update_every=cfg.learner.target_update_every)


def to_rllib_rrt(cfg: Config, *, rllib_eval_episodes: int = 0):
    """RLlib's DQN as for `rllib_dqn`, sampling from the forest; the buffer keeps all N transitions."""
    from ray.rllib.algorithms.dqn import DQNConfig

    rl = rb.rllib_dqn_config(cfg, rrt_plan(cfg), buffer_capacity=cfg.tree.n_samples, epsilon=0.0,
                             rllib_eval_episodes=rllib_eval_episodes)
    rl = rl.env_runners(env_runner_cls=rrt_env_runner_cls(cfg))
    if rllib_eval_episodes:
        rl = rl.evaluation(evaluation_config=DQNConfig.overrides(explore=False, env_runner_cls=SingleAgentEnvRunner))
    return rl


def build_rllib_rrt(cfg: Config, *, rllib_eval_episodes: int = 0):
    """The algorithm with our initial weights loaded (for run_rllib_rrt and tests)."""
    start_ray()
    probe = make_env(cfg.env)
    algo = to_rllib_rrt(cfg, rllib_eval_episodes=rllib_eval_episodes).build_algo()
    rw.load_weights(algo, rw.initial_weights(cfg, probe.obs_dim, probe.n_actions))
    rw.seed_replay(algo, cfg)
    return algo


def run_rllib_rrt(cfg: Config, on_eval: Optional[Callable[[dict], None]] = None, *,
                  rllib_eval_episodes: int = 0, evaluator=None, on_divergence=None, keep=None) -> ArmResult:
    """Arm `rllib_rrt`: RLlib's DQN, fed by the forest, scored by our evaluator."""
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    plan = rrt_plan(cfg)
    algo = build_rllib_rrt(cfg, rllib_eval_episodes=rllib_eval_episodes)
    try:
        rows, env_steps, updates = rb.train_and_evaluate(algo, cfg, plan, "rllib_rrt", on_eval, evaluator,
                                                         on_divergence, keep=keep)
        runner = algo.env_runner
        obs_dim = make_env(cfg.env).obs_dim
        map_err = rw.q_mapping_error(algo.get_module(rw.MODULE_ID), rw.learner_weights(algo), cfg, obs_dim)
        buffer = rw.replay_contents(algo.local_replay_buffer)
        tree = runner.explorer.stats() if runner.explorer is not None else {}
        tree["tree/chains_done"] = float(runner.chains_done)
        tree["tree/transitions_sent"] = float(runner.transitions_sent)
        tree["buffer/timesteps"] = float(algo.local_replay_buffer.get_num_timesteps())
    finally:
        algo.stop()
    return ArmResult(rows=rows, env_steps_by_phase={"rllib_sampled": env_steps}, updates=updates,
                     wall_s=time.perf_counter() - t0,
                     extra={"buffer": buffer, "tree": tree,
                            "rllib": {"plan": asdict(plan), "q_mapping_rel_err": map_err}})


def run_arm(ctx) -> ArmResult:
    """`registry.ARMS`-style entry: a `context.Context` in, rows logged to its recorder and evaluator."""
    return run_rllib_rrt(ctx.cfg, on_eval=ctx.recorder.log if ctx.recorder is not None else None,
                         evaluator=ctx.evaluator, on_divergence=lambda err: ctx.warn_divergence("rllib_rrt:train", err),
                         keep=ctx.keep)
