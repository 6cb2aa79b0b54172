"""What every arm shares: its seeds, its result, the context it runs in, and the result's summary.

    Seeds        every random stream of a run, spawned from the one root seed
    ArmResult    an arm's evaluation rows, env steps by phase, updates, wall time, extras
    Context      config, env facts, seeds, evaluator, recorder, progress bars, a fresh learner, and the
                 weights of each arm:phase's selected snapshot so far (its policy file)
    merge_stats  one figure per tree statistic over the workers
    arm_summary  an ArmResult as the run summary's entry for its arm
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from rrt_ray.envs import get_spec, make_env
from rrt_ray.envs.registry import q_bounds
from rrt_ray.evaluation.evaluate import Evaluator
from rrt_ray.evaluation.results import VAL_KEY, Recorder, SnapshotKeeper, selection_figures, solve_row
from rrt_ray.learner import DQNLearner
from rrt_ray.learner.forest_policy import ForestQ
from rrt_ray.learner.numpy_q import NumpyQ


@dataclass
class Seeds:
    """Every random stream of a run, spawned from the one root seed."""

    learner_init: int
    minibatch: np.random.SeedSequence
    guide_pool: np.random.SeedSequence
    tree: np.random.SeedSequence
    fixed_pool: np.random.SeedSequence
    dqn: np.random.SeedSequence
    sb3: np.random.SeedSequence
    restarts: np.random.SeedSequence

    @classmethod
    def from_root(cls, seed: int) -> "Seeds":
        # a new stream goes last: spawn(n)'s first children do not depend on n, so the others stay as they were
        init, minibatch, guide, tree, fixed, dqn, sb3, restarts = np.random.SeedSequence(seed).spawn(8)
        return cls(int(init.generate_state(1)[0]), minibatch, guide, tree, fixed, dqn, sb3, restarts)

    def learner(self, restart: int) -> tuple[int, np.random.SeedSequence]:
        """(init seed, minibatch stream) of learner.restarts' learner `restart` (0: the run's usual pair). Built
        from the stream's key, not spawned from it: spawn counts its calls, so it would not repeat."""
        if restart == 0:
            return self.learner_init, self.minibatch
        own = np.random.SeedSequence(self.restarts.entropy, spawn_key=(*self.restarts.spawn_key, restart))
        init, minibatch = own.spawn(2)
        return int(init.generate_state(1)[0]), minibatch

    def workers(self, stream: np.random.SeedSequence, n: int) -> list[np.random.SeedSequence]:
        return stream.spawn(n)


@dataclass
class ArmResult:
    rows: list[dict] = field(default_factory=list)
    env_steps_by_phase: dict[str, int] = field(default_factory=dict)
    updates: int = 0
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)


class Context:
    """What every arm needs: config, env facts, seeds, evaluator, recorder, progress bars."""

    def __init__(self, cfg, recorder: Recorder | None, progress: bool):
        torch.set_num_threads(1)  # explorers, learner and Ray workers share the cores
        self.cfg = cfg
        self.spec = get_spec(cfg.env.id)
        probe = make_env(cfg.env)
        self.obs_dim, self.n_actions = probe.obs_dim, probe.n_actions
        self.grid_spec = getattr(probe, "grid_spec", None)  # network.input_features egocentric
        self.max_episode_steps = probe.max_episode_steps
        space = probe.env.observation_space
        self.obs_bounds = (np.asarray(space.low, np.float64).reshape(-1), np.asarray(space.high, np.float64).reshape(-1))
        self.seeds = Seeds.from_root(cfg.run.seed)
        self.evaluator = Evaluator(env_cfg=cfg.env, eval_cfg=cfg.eval, activation=cfg.network.activation)
        self.recorder = recorder
        self.progress = progress
        self.n_workers = max(cfg.explorer.num_actors, 1)
        self.checkpoint = None  # runs.checkpoint.RunCheckpoint, set by run(); online mode saves into it
        self.q_bounds = q_bounds(self.spec, cfg.learner.gamma, cfg.env.reward_shaping)
        self._warned_q: set[str] = set()
        self.divergences: list[dict] = []  # learner.on_divergence warn: each learner's first divergence, by arm:phase
        self.kept: dict[str, SnapshotKeeper] = {}  # arm:phase -> the weights of the row select_snapshot will pick
        # every explorer-actor restart of the run, every pool's (pools come and go; a resume puts them back)
        self.restart_events: list[dict] = []

    def new_learner(self, value_target: str | None = None, updates: int | None = None,
                    seed: int | None = None) -> DQNLearner:
        return DQNLearner(obs_dim=self.obs_dim, n_actions=self.n_actions, network_cfg=self.cfg.network,
                          learner_cfg=self.cfg.learner, seed=self.seeds.learner_init if seed is None else seed,
                          q_bounds=self.q_bounds,
                          value_target=value_target, input_bounds=self.obs_bounds, total_updates=updates,
                          grid_spec=self.grid_spec)

    def bar(self, total: int, desc: str):
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, disable=not self.progress, leave=False, dynamic_ncols=True)

    def evaluate(self, arm: str, phase: str, learner: DQNLearner, env_steps: int, t0: float,
                 metrics: dict | None = None, policy=None) -> dict:
        """One evaluation row of the learner's greedy policy (or of `policy`, obs -> action values)."""
        row = {"arm": arm, "phase": phase, "updates": learner.updates, "env_steps": env_steps,
               "wall_s": round(time.perf_counter() - t0, 3)}
        weights = learner.get_weights()[1]  # a copy: later updates do not touch it
        row.update(self.evaluator(weights) if policy is None else self.evaluator.score(policy))
        row.update(metrics or {})
        self.keep(row, weights, forest=policy)
        key = f"{arm}:{phase}"
        if learner.q_bound_exceeded_at is not None and key not in self._warned_q:
            self._warned_q.add(key)
            lo, hi = self.q_bounds
            print(f"[rrt-ray] warning: {key}: Q left the bounds the rewards allow [{lo:g}, {hi:g}] at update "
                  f"{learner.q_bound_exceeded_at} (the learner over-extrapolates; see "
                  f"learner.clip_targets)", file=sys.stderr)
        if learner.diverged is not None:
            self.warn_divergence(key, learner.diverged)
        if self.recorder is not None:
            self.recorder.log(row)
        return row

    def evaluate_forest(self, arm: str, graph, learner: DQNLearner, env_steps: int, t0: float,
                        metrics: dict | None = None, phase: str = "forest") -> dict:
        """The same snapshot acting through the forest where it holds the state (eval.forest_policy): a
        `forest` row, kept like any other for the snapshot selection."""
        vertices, q = graph.forest_values()
        radius = graph.lookup_radius() if self.cfg.eval.forest_radius is None else self.cfg.eval.forest_radius
        policy = ForestQ(vertices, q, NumpyQ(learner.get_weights()[1], self.cfg.network.activation),
                         radius=radius, floor=graph.low, memory=self.cfg.eval.forest_memory,
                         repeat_cost=self.cfg.learner.margin if self.cfg.learner.margin_weight > 0 else 0.0)
        seen = {**(metrics or {}), "graph/forest_vertices": float(vertices.n_vertices),
                "graph/forest_radius": radius}
        return self.evaluate(arm, phase, learner, env_steps, t0, seen, policy=policy)

    def keep(self, row: dict, weights, forest=None) -> None:
        """Hold the weights of the row select_snapshot will pick among this arm:phase's rows (best validation
        mean; ties: the best neighbours, then the earliest); without validation seeds, the latest."""
        self.kept.setdefault(f"{row['arm']}:{row['phase']}", SnapshotKeeper()).add(
            row, {"weights": weights, "forest": forest})

    def kept_state(self, arm: str) -> dict:
        """The arm's keepers as plain data, for a checkpoint or the trip back from a Ray task (a forest policy
        as its `arrays()`)."""
        def plain(held):
            if held is None:
                return None
            forest = held["payload"]["forest"]
            return {**held, "payload": {**held["payload"], "forest": None if forest is None else forest.arrays()}}

        return {k: {"vals": keeper.vals, "best": plain(keeper.best), "tail": plain(keeper.tail)}
                for k, keeper in self.kept.items() if k.split(":", 1)[0] == arm}

    def load_kept(self, state: dict) -> None:
        def live(held):
            if held is None:
                return None
            forest = held["payload"]["forest"]
            if forest is not None:
                forest = ForestQ.from_arrays(forest, NumpyQ(held["payload"]["weights"], self.cfg.network.activation))
            return {**held, "payload": {**held["payload"], "forest": forest}}

        for key, v in state.items():
            if "vals" not in v:  # a checkpoint written before the tie rule: the one row it kept
                val = v["row"].get(VAL_KEY)
                v = {"vals": [] if val is None else [float(val)], "tail": None,
                     "best": {"row": v["row"], "payload": {"weights": v["weights"], "forest": v.get("forest")},
                              "index": 0}}
            self.kept[key] = SnapshotKeeper(v["vals"], live(v["best"]), live(v["tail"]))

    def take_kept(self, arm: str, phase: str) -> dict | None:
        """The arm's kept snapshot of `phase` ({"row", "weights", "forest"}); every snapshot it kept is let go
        (its weights are done)."""
        keeper = self.kept.get(f"{arm}:{phase}")
        picked = None if keeper is None else keeper.result()
        for key in [k for k in self.kept if k.split(":", 1)[0] == arm]:
            del self.kept[key]
        return None if picked is None else {"row": picked[0], **picked[1]}

    def warn_divergence(self, key: str, err) -> None:
        """learner.on_divergence warn: the first divergence of each arm:phase is printed and kept for the summary."""
        if f"diverged {key}" not in self._warned_q:
            self._warned_q.add(f"diverged {key}")
            err.arm = key
            self.divergences.append(err.as_dict())
            print(f"[rrt-ray] warning: {err} (learner.on_divergence=warn: going on; the summary records it)",
                  file=sys.stderr)


def restart_phase(phase: str, restart: int) -> str:
    """learner.restarts' name for `phase` of learner `restart` (0: the phase itself)."""
    return phase if restart == 0 else f"{phase}.{restart + 1}"


def is_restart_phase(phase) -> bool:
    return isinstance(phase, str) and "." in phase


def is_forest_phase(phase) -> bool:
    """A forest-policy row (phase forest, or a restart's forest.N)."""
    return isinstance(phase, str) and phase.split(".", 1)[0] == "forest"


def merge_stats(stats: list[dict]) -> dict:
    """Sum counts over workers; average ratios and means."""
    out = {}
    for key in stats[0]:
        vals = [s[key] for s in stats]
        out[key] = float(np.mean(vals)) if ("ratio" in key or "mean" in key or "per_node" in key) else float(
            np.max(vals) if key.endswith("_max") else np.sum(vals))
    return out



def arm_summary(result: ArmResult, threshold: float) -> dict:
    """Final snapshot (test seeds), the validation-selected snapshot and updates-to-solve (picked on the
    validation seeds, reported on the test seeds), paper_style, env steps, extras."""
    evals = [r for r in result.rows]
    # the final snapshot is the network's, of its first learner (learner.restarts adds fresh.2, forest.2, ...)
    last = [r for r in evals if not is_forest_phase(r.get("phase")) and not is_restart_phase(r.get("phase"))][-1]
    forest = [r for r in evals if r.get("phase") == "forest"]
    if forest:
        result.extra["forest_eval_return_mean"] = forest[-1]["eval/return_mean"]
        result.extra["forest_eval_return_std"] = forest[-1]["eval/return_std"]
    solved = solve_row(evals, threshold)
    # rows time their phase (an offline learner's clock starts after the forest is grown): shift them to the arm's
    before = result.wall_s - max((float(r.get("wall_s", 0.0)) for r in evals), default=0.0)
    return {
        "eval_return_mean": last["eval/return_mean"],
        "eval_return_std": last["eval/return_std"],
        **selection_figures(evals, threshold),
        # wall time and env steps of the arm when its first snapshot reached the threshold on the validation seeds
        "solve_wall_s": None if solved is None or "wall_s" not in solved else round(float(solved["wall_s"]) + before, 2),
        "solve_env_steps": None if solved is None or "env_steps" not in solved else int(solved["env_steps"]),
        "paper_style_best": max(r["eval/paper_style_return"] for r in evals),
        "env_steps": int(sum(result.env_steps_by_phase.values())),
        "env_steps_by_phase": result.env_steps_by_phase,
        "updates": result.updates,
        "wall_s": round(result.wall_s, 2),
        **{k: v for k, v in result.extra.items() if k != "buffer"},
    }
