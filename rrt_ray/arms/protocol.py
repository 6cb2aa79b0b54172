"""The paper's protocol (and its two baselines) in one process.

rrt (paper mode):  (a) guide  = DQN trained on a random-walk pool
                   (b) forest = N transitions grown with the frozen guide's softmax-Q
                   (c) fresh  = a new DQN trained on the forest only
fixed_buffer:      a new DQN trained on a fixed pool of random-policy transitions
dqn:               online epsilon-greedy DQN with a circular buffer
Every arm shares the learner, network (same initial weights), batch size and number of updates,
is scored by the one evaluator, and counts every env step of every phase.
"""

from __future__ import annotations

import contextlib
import sys
import time

import numpy as np

from rrt_ray.arms.context import ArmResult, Context, merge_stats, restart_phase
from rrt_ray.buffer import UniformReplay
from rrt_ray.distributed.pool import make_pool
from rrt_ray.distributed.tasks import RayTasks, learners_on_ray
from rrt_ray.errors import DivergenceError
from rrt_ray.learner import DQNLearner
from rrt_ray.learner.graph_values import GraphTargets
from rrt_ray.types import Transitions


def collect(ctx: Context, kind: str, stream, n: int, desc: str, **kw) -> tuple[Transitions, list[dict]]:
    """Grow n transitions with `kind` collectors (inline or Ray actors), with a progress bar."""
    chunk = ctx.cfg.explorer.grow_chunk * ctx.n_workers  # each actor grows one grow_chunk per call
    parts = []
    with make_pool(kind, ctx.cfg, ctx.seeds.workers(stream, ctx.n_workers), on_restart=ctx.restart_events.append,
                   **kw) as pool, ctx.bar(n, desc) as bar:
        done = 0
        while done < n:
            k = min(chunk, n - done)
            parts.append(pool.grow(k))
            done += k
            bar.update(k)
        stats = pool.stats()
    return Transitions.concatenate(parts), stats


def train_offline(ctx: Context, arm: str, phase: str, learner: DQNLearner, data: Transitions,
                  updates: int, env_steps: int, restart: int = 0) -> list[dict]:
    """`updates` minibatch updates on a fixed pool, evaluated every learner.eval_every updates; `restart`:
    learner.restarts' learner of that index (its own minibatch stream, its rows' phases suffixed .N)."""
    cfg = ctx.cfg.learner
    buffer = UniformReplay(len(data), ctx.obs_dim)
    buffer.add(data)  # a fixed pool: slot i holds data[i]
    rng = np.random.default_rng(ctx.seeds.learner(restart)[1])
    t0 = time.perf_counter()
    graph = None
    if learner.value_target in ("graph", "td_graph_bound"):
        graph = GraphTargets(data, learner, ctx.q_bounds[0] if ctx.q_bounds else None,
                             max_path=ctx.max_episode_steps if ctx.spec.goal_on_termination else 0)
    forest = ctx.cfg.eval.forest_policy and graph is not None and phase == "fresh"

    def evaluate(metrics=None) -> None:
        rows.append(ctx.evaluate(arm, restart_phase(phase, restart), learner, env_steps, t0, metrics))
        if forest:  # the same snapshot acting through the forest where it holds the state
            rows.append(ctx.evaluate_forest(arm, graph, learner, env_steps, t0, {**(metrics or {}), **graph.stats()},
                                            phase=restart_phase("forest", restart)))

    rows: list[dict] = []
    evaluate()
    margin = cfg.margin_weight > 0 and graph is not None
    with ctx.bar(updates, f"{arm}:{phase} updates") as bar:
        for u in range(1, updates + 1):
            batch = buffer.sample(cfg.batch_size, rng)
            if graph is not None:
                batch["graph_target"] = graph.at(batch["index"], update=u - 1)
            if margin:
                batch.update(graph.expert_batch(cfg.batch_size, rng))
            metrics = learner.update(batch)
            bar.update(1)
            if u % cfg.eval_every == 0 or u == updates:
                evaluate(metrics)
    return rows


# -- the three arms ------------------------------------------------------------------------------
def run_rrt_paper(ctx: Context) -> ArmResult:
    cfg = ctx.cfg
    t0 = time.perf_counter()
    phases: dict[str, int] = {}
    extra: dict = {}
    version, weights = 0, None  # guide.pool_size 0: no guide, a uniform rollout policy (euclidean_state)
    if cfg.guide.pool_size > 0:
        # (a) the guide: a DQN trained on a random-walk pool
        pool, _ = collect(ctx, "random", ctx.seeds.guide_pool, cfg.guide.pool_size, "rrt:guide pool")
        guide_updates = cfg.guide.updates or cfg.learner.updates
        guide = ctx.new_learner(updates=guide_updates)
        guide_rows = train_offline(ctx, "rrt", "guide", guide, pool, guide_updates, env_steps=len(pool))
        phases["guide_pool"] = len(pool)
        extra["guide_final_eval"] = guide_rows[-1]["eval/return_mean"]
        version, weights = guide.get_weights()
    # (b) the forest, grown with the frozen guide
    forest, tree_stats = collect(ctx, "rrt", ctx.seeds.tree, cfg.tree.n_samples, "rrt:forest",
                                 weights=weights, version=version,
                                 goal_on_termination=ctx.spec.goal_on_termination)
    phases["tree"] = len(forest)
    # (c) a fresh agent trained on the forest only (with eval.forest_policy, also scored acting through the forest);
    # learner.restarts > 1: more fresh agents on the same forest, the validation seeds choosing among all their rows
    env_steps = sum(phases.values())
    later, on_ray = range(1, cfg.learner.restarts), learners_on_ray(cfg)
    if later:
        extra["restarts_on_ray"] = on_ray
    with (RayTasks(train_restart) if on_ray else contextlib.nullcontext()) as tasks:
        beside = [tasks.submit(cfg, forest, env_steps, r) for r in later] if tasks else []  # start before the first
        fresh, rows = train_fresh(ctx, forest, env_steps, 0)  # the run's own learner: the summary's counters
        for r in later:
            rows += (take_restart(ctx, tasks.result(beside[r - 1])) if tasks
                     else train_fresh(ctx, forest, env_steps, r)[1])
    return ArmResult(rows=rows, env_steps_by_phase=phases, updates=fresh.updates, wall_s=time.perf_counter() - t0,
                     extra={"tree": merge_stats(tree_stats), **extra, "buffer": forest,
                            "q_bound_exceeded_at": fresh.q_bound_exceeded_at})


def train_fresh(ctx: Context, forest: Transitions, env_steps: int, restart: int) -> tuple[DQNLearner, list[dict]]:
    """Learner `restart` of learner.restarts (0: the run's usual one), fresh, trained on the forest only."""
    learner = ctx.new_learner(seed=ctx.seeds.learner(restart)[0])
    return learner, train_offline(ctx, "rrt", "fresh", learner, forest, ctx.cfg.learner.updates, env_steps,
                                  restart=restart)


# -- learner.restarts' later learners on Ray tasks, beside the first -----------------------------------
class _Rows(list):
    """A Ray task's recorder: rows kept in order for the driver's recorder (a divergence keeps those before it)."""

    def log(self, row: dict) -> None:
        self.append(row)


def train_restart(cfg, forest: Transitions, env_steps: int, restart: int) -> dict:
    """Learner `restart` of learner.restarts on the forest, in a context of its own (on a Ray task): the same
    seeds, evaluator and single torch thread as in the driver, so its rows are those it would have there."""
    rows = _Rows()
    ctx = Context(cfg, recorder=rows, progress=False)
    stopped = None
    try:
        train_fresh(ctx, forest, env_steps, restart)
    except DivergenceError as err:  # learner.on_divergence stop: handed to the driver after its rows
        stopped = err
    return {"rows": list(rows), "kept": ctx.kept_state("rrt"), "divergences": ctx.divergences, "stopped": stopped}


def take_restart(ctx: Context, done: dict) -> list[dict]:
    """A Ray task's learner into the driver's context: its rows recorded, its kept snapshots and divergence
    warnings taken in, and a divergence that stopped it raised here."""
    for row in done["rows"]:
        if ctx.recorder is not None:
            ctx.recorder.log(row)
    ctx.load_kept(done["kept"])
    ctx.divergences += done["divergences"]
    if done["stopped"] is not None:
        raise done["stopped"]
    return done["rows"]


def run_fixed_buffer(ctx: Context) -> ArmResult:
    cfg = ctx.cfg
    t0 = time.perf_counter()
    size = cfg.baselines.fixed_buffer_size or cfg.tree.n_samples
    pool, _ = collect(ctx, "random", ctx.seeds.fixed_pool, size, "fixed_buffer:pool")
    learner = ctx.new_learner()
    rows = train_offline(ctx, "fixed_buffer", "train", learner, pool, cfg.learner.updates, env_steps=len(pool))
    return ArmResult(rows=rows, env_steps_by_phase={"random_pool": len(pool)}, updates=learner.updates,
                     wall_s=time.perf_counter() - t0,
                     extra={"buffer": pool, "q_bound_exceeded_at": learner.q_bound_exceeded_at})


def epsilon_at(step: int, total: int, b) -> float:
    frac = min(step / max(b.epsilon_fraction * total, 1.0), 1.0)
    return b.epsilon_start + frac * (b.epsilon_end - b.epsilon_start)


def run_dqn(ctx: Context) -> ArmResult:
    """Standard online DQN: epsilon-greedy collection and updates interleaved, circular buffer."""
    cfg, b = ctx.cfg, ctx.cfg.baselines
    t0 = time.perf_counter()
    total = b.dqn_env_steps or cfg.tree.n_samples
    learner = ctx.new_learner(value_target="td")  # standard DQN: graph targets are for fixed pools
    version, weights = learner.get_weights()
    buffer = UniformReplay(b.dqn_buffer_capacity, ctx.obs_dim, circular=True)
    rng = np.random.default_rng(ctx.seeds.minibatch)
    U = cfg.learner.updates
    rows = [ctx.evaluate("dqn", "train", learner, 0, t0)]
    span = total - b.dqn_learning_starts
    # inline: one env step at a time; on a Ray actor a round trip per step would dominate, so
    # grow_chunk steps per call, with epsilon and weights updated once per chunk
    chunk = 1 if cfg.explorer.num_actors == 0 else cfg.explorer.grow_chunk
    with make_pool("epsilon_greedy", cfg, ctx.seeds.workers(ctx.seeds.dqn, 1), weights=weights, version=version,
                   on_restart=ctx.restart_events.append) as collector, ctx.bar(total, "dqn:env steps") as bar:
        for start in range(0, total, chunk):
            k = min(chunk, total - start)
            step = start + k
            collector.call("set_epsilon", epsilon_at(start, total, b))
            buffer.add(collector.grow(k))
            bar.update(k)
            # spread U updates evenly over the steps after learning_starts
            due = U * max(0, step - b.dqn_learning_starts) // span
            while learner.updates < due:
                metrics = learner.update(buffer.sample(cfg.learner.batch_size, rng))
                if learner.updates % cfg.learner.eval_every == 0 or learner.updates == U:
                    rows.append(ctx.evaluate("dqn", "train", learner, step, t0, metrics))
            if learner.updates and learner.version != version:
                version, weights = learner.get_weights()
                collector.set_weights(version, weights)
    return ArmResult(rows=rows, env_steps_by_phase={"epsilon_greedy": total}, updates=learner.updates,
                     wall_s=time.perf_counter() - t0,
                     extra={"buffer": buffer.contents(), "q_bound_exceeded_at": learner.q_bound_exceeded_at})
