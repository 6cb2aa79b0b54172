"""Online RRT-RL (the paper's §6 future work): the forest is guided by the learner as it learns.

    warm-up   W random-walk steps into the buffer (explorer.warmup_steps, counted), learnt on
    loop      merge every batch that has arrived, each transition exactly once; its actor grows the next
              (learner.target td_graph_bound: rebuild the graph values once the buffer grew by a quarter)
              learn explorer.updates_per_sample updates per collected transition (the rest at the end)
              publish (version, weights) every explorer.sync_every updates: the forests re-embed
              evaluate every learner.eval_every updates; checkpoint after it
The env-step budget is warm-up + tree.n_samples; no separately trained guide, nothing uncounted.
Inline (num_actors 0) the same loop grows one chunk at a time in the driver.
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from rrt_ray.arms.context import ArmResult, Context, merge_stats
from rrt_ray.buffer import UniformReplay
from rrt_ray.distributed.collect import CollectionPool, InlinePool, worker_factory
from rrt_ray.distributed.pool import make_pool
from rrt_ray.learner.graph_values import GrowingGraphTargets
from rrt_ray.runs import checkpoint as ckpt
from rrt_ray.types import Transitions

ARM = "rrt"
CLOCK = ("explorer/wait_s", "explorer/publish_s", "learner/update_s", "eval/wall_s", "graph/build_s")


class Feed:
    """Batches of new transitions until `budget` have been collected.

    One request per worker, refilled as soon as it is collected. On Ray actors the next chunk grows while
    the learner trains, and batches are taken as they arrive (no lockstep); inline, a request is grown when
    it is collected, so each chunk is one call in the driver with the weights it holds then.
    """

    def __init__(self, pool: CollectionPool, budget: int, chunk: int, received: int = 0):
        self.pool, self.budget, self.chunk, self.received = pool, budget, chunk, received

    @property
    def collecting(self) -> bool:
        return self.received < self.budget

    def _left(self) -> int:
        return self.budget - self.received - self.pool.pending()

    def _refill(self) -> None:
        for i in self.pool.live:
            k = min(self.chunk, self._left())
            if k > 0 and not self.pool.pending(i):
                self.pool.submit(i, k)

    def take(self) -> list[Transitions]:
        """At least one batch while collecting (blocks for it); [] once the budget is spent."""
        self._refill()
        got = [t for _, t in self.pool.collect()] if self.pool.pending() else []
        self.received += sum(len(t) for t in got)
        self._refill()
        return got

    def drain(self) -> list[Transitions]:
        """Everything in flight, refilling nothing: forests then hold exactly what was merged."""
        got = [t for _, t in self.pool.drain()]
        self.received += sum(len(t) for t in got)
        return got


class Lag:
    """Staleness: learner version minus the version each merged transition was collected with."""

    def __init__(self, hist: dict | None = None):
        self.hist = {int(k): int(v) for k, v in (hist or {}).items()}  # lag -> count
        self.window: list[np.ndarray] = []

    def add(self, learner_version: int, t: Transitions) -> None:
        lag = learner_version - t.weights_version.astype(np.int64)
        self.window.append(lag)
        values, counts = np.unique(lag, return_counts=True)
        for v, c in zip(values.tolist(), counts.tolist()):
            self.hist[v] = self.hist.get(v, 0) + c

    def recent(self) -> dict[str, float]:
        """Mean and max over the transitions merged since the last call."""
        lag = np.concatenate(self.window) if self.window else np.zeros(0)
        self.window = []
        return {"explorer/weights_lag_mean": float(lag.mean()) if lag.size else 0.0,
                "explorer/weights_lag_max": float(lag.max()) if lag.size else 0.0}

    def summary(self) -> dict[str, float]:
        if not self.hist:
            return {}
        lags = np.array(sorted(self.hist))
        counts = np.array([self.hist[v] for v in lags])
        cdf = np.cumsum(counts) / counts.sum()
        return {"explorer/weights_lag_mean": float((lags * counts).sum() / counts.sum()),
                "explorer/weights_lag_p95": float(lags[np.searchsorted(cdf, 0.95)]),
                "explorer/weights_lag_max": float(lags.max())}


@dataclass
class _State:
    """Everything the loop carries from one iteration to the next (and what a checkpoint holds)."""

    learner: object
    buffer: UniformReplay
    rng: np.random.Generator
    published: tuple  # (version, weights) the explorers hold
    rows: list
    lag: Lag
    t0: float
    received: int = 0  # tree transitions merged
    workers: list | None = None  # each explorer's checkpointed state, when resuming
    restarts: list = field(default_factory=list)
    graph: GrowingGraphTargets | None = None  # learner.target td_graph_bound: values over the buffer so far
    # where the driver's wall time went: waiting for batches (inline: growing them), updates, evaluations, graphs
    clock: dict = field(default_factory=lambda: dict.fromkeys(CLOCK, 0.0))


def run_rrt_online(ctx: Context) -> ArmResult:
    cfg, e, U = ctx.cfg, ctx.cfg.explorer, ctx.cfg.learner.updates
    saved = ctx.checkpoint.load_loop(ARM) if ctx.checkpoint is not None else None
    s = _start(ctx) if saved is None else _restore(ctx, saved)
    with make_pool("rrt", cfg, ctx.seeds.workers(ctx.seeds.tree, ctx.n_workers), weights=s.published[1],
                   version=s.published[0], goal_on_termination=ctx.spec.goal_on_termination,
                   on_restart=ctx.restart_events.append) as pool:
        if s.workers is not None:  # each explorer back to its forest and RNG (it already holds the published weights)
            pool.restore(s.workers, s.restarts)
        feed = Feed(pool, cfg.tree.n_samples, e.grow_chunk, s.received)
        with ctx.bar(cfg.tree.n_samples, "rrt:online env steps") as bar:
            bar.update(s.received)
            while feed.collecting or s.learner.updates < U:
                # 1. merge what the explorers sent: every transition once, staleness logged; graph values over it
                with _timed(s, "explorer/wait_s"):
                    batches = feed.take()
                _merge(s, batches, bar)
                _rebuild_graph(s, final=not feed.collecting)
                # 2. learn at the configured ratio (3. publish, evaluate); after the budget, the rest
                due = min(U, int(_ratio(cfg) * len(s.buffer))) if feed.collecting else U
                evaluated = _learn(ctx, s, pool, due)
                # 4. checkpoint at a loop boundary, so a resumed run continues exactly from here
                if evaluated and ctx.checkpoint is not None:
                    _merge(s, feed.drain(), bar)  # forests now hold exactly what the buffer holds
                    s.received = feed.received
                    _save(ctx, s, pool)
        stats, restarts = pool.stats(), pool.restarts
    warm = e.warmup_steps
    return ArmResult(rows=s.rows, env_steps_by_phase={"warmup": warm, "tree": len(s.buffer) - warm},
                     updates=s.learner.updates, wall_s=time.perf_counter() - s.t0,
                     extra={"tree": merge_stats(stats), "explorer": {**s.lag.summary(), "explorer/restarts": restarts},
                            **({"graph": s.graph.stats()} if s.graph is not None else {}),
                            "clock": {k: round(v, 2) for k, v in s.clock.items()},
                            "buffer": s.buffer.contents()})


def _ratio(cfg) -> float:
    """Updates per collected transition: explorer.updates_per_sample, or learner.updates spread over the budget."""
    e = cfg.explorer
    return e.updates_per_sample or cfg.learner.updates / (e.warmup_steps + cfg.tree.n_samples)


@contextmanager
def _timed(s: _State, key: str):
    start = time.perf_counter()
    try:
        yield
    finally:
        s.clock[key] += time.perf_counter() - start


def _rebuild_graph(s: _State, final: bool) -> None:
    if s.graph is not None and s.graph.due(len(s.buffer), final):
        with _timed(s, "graph/build_s"):
            s.graph.rebuild(s.buffer.contents())


def _merge(s: _State, batches: list[Transitions], bar) -> None:
    for t in batches:
        s.lag.add(s.learner.version, t)
        s.buffer.add(t)
        bar.update(len(t))


def _learn(ctx: Context, s: _State, pool, due: int) -> bool:
    """Updates up to `due`: publish every sync_every, evaluate every eval_every. True if it evaluated."""
    e, lc = ctx.cfg.explorer, ctx.cfg.learner
    evaluated = False
    while s.learner.updates < due:
        batch = s.buffer.sample(lc.batch_size, s.rng)
        if s.graph is not None:
            batch["graph_target"] = s.graph.at(batch["index"], update=s.learner.updates)
        with _timed(s, "learner/update_s"):
            metrics = s.learner.update(batch)
        if s.learner.updates % e.sync_every == 0:
            s.published = s.learner.get_weights()
            if pool is not None:  # one ray.put; every actor re-embeds its forest with the new Q (inline: here)
                with _timed(s, "explorer/publish_s"):
                    pool.set_weights(*s.published)
        if s.learner.updates % lc.eval_every == 0 or s.learner.updates == lc.updates:
            _evaluate(ctx, s, {**metrics, **s.lag.recent()})
            evaluated = True
    return evaluated


def _evaluate(ctx: Context, s: _State, metrics: dict | None = None) -> None:
    """The network's greedy policy; with eval.forest_policy and graph values, also the forest policy."""
    with _timed(s, "eval/wall_s"):
        s.rows.append(ctx.evaluate(ARM, "online", s.learner, len(s.buffer), s.t0, metrics))
        if ctx.cfg.eval.forest_policy and s.graph is not None and s.graph.current is not None:
            s.rows.append(ctx.evaluate_forest(ARM, s.graph.current, s.learner, len(s.buffer), s.t0,
                                              {**(metrics or {}), **s.graph.stats()}))


def _save(ctx: Context, s: _State, pool: CollectionPool) -> None:
    """The loop at this boundary as checkpoint/<arm>.npz (runs/checkpoint.py says what it holds)."""
    ctx.checkpoint.save_loop(ARM, {
        "learner": np.frombuffer(s.learner.save(), np.uint8),
        "buffer": s.buffer.state_dict(),
        "rng": s.rng.bit_generator.state,
        "published": {"version": int(s.published[0]), "weights": s.published[1]},
        "workers": pool.call("get_state"),
        "restarts": pool.restart_counts,
        "restart_events": ctx.restart_events,
        "received": int(s.received),
        "graph_size": int(s.graph.size) if s.graph is not None else 0,
        "graph_builds": int(s.graph.builds) if s.graph is not None else 0,
        "lag_hist": {str(k): v for k, v in s.lag.hist.items()},
        "rows": s.rows,
        "eval_env_steps": int(ctx.evaluator.env_steps),
        "wall_s": time.perf_counter() - s.t0,
        "clock": s.clock,
        "kept": ctx.kept_state(ARM),  # its policy so far
    })


def _start(ctx: Context) -> _State:
    """A fresh learner, the warm-up's W random-walk steps (counted), and the updates they are due."""
    cfg, e = ctx.cfg, ctx.cfg.explorer
    learner = ctx.new_learner()
    s = _State(learner=learner, buffer=UniformReplay(e.warmup_steps + cfg.tree.n_samples, ctx.obs_dim),
               rng=np.random.default_rng(ctx.seeds.minibatch), published=learner.get_weights(), rows=[],
               lag=Lag(), t0=time.perf_counter(), graph=_graph(ctx, learner))
    _evaluate(ctx, s)
    if e.warmup_steps:
        # in the driver whatever the mode: milliseconds here, seconds to start a pool of actors
        walker = InlinePool([worker_factory("random", cfg, ctx.seeds.guide_pool)])
        s.buffer.add(walker.grow(e.warmup_steps))
        _rebuild_graph(s, final=False)
        # learn on the warm-up first, so the forest starts from a Q that has seen data
        _learn(ctx, s, None, min(cfg.learner.updates, int(_ratio(cfg) * len(s.buffer))))
    return s


def _graph(ctx: Context, learner) -> GrowingGraphTargets | None:
    if learner.value_target != "td_graph_bound":
        return None
    return GrowingGraphTargets(learner, ctx.q_bounds[0] if ctx.q_bounds else None,
                               max_path=ctx.max_episode_steps if ctx.spec.goal_on_termination else 0)


def _restore(ctx: Context, saved: dict) -> _State:
    cfg = ctx.cfg
    learner = ctx.new_learner()
    learner.restore(saved["learner"].tobytes())
    buffer = UniformReplay(cfg.explorer.warmup_steps + cfg.tree.n_samples, ctx.obs_dim)
    buffer.load_state_dict(saved["buffer"])
    rng = np.random.default_rng(ctx.seeds.minibatch)
    rng.bit_generator.state = saved["rng"]
    s = _State(learner=learner, buffer=buffer, rng=rng, rows=saved["rows"], lag=Lag(saved["lag_hist"]),
               published=(saved["published"]["version"], saved["published"]["weights"]),
               t0=time.perf_counter() - saved["wall_s"], received=saved["received"], workers=saved["workers"],
               restarts=saved["restarts"], graph=_graph(ctx, learner),
               clock={**dict.fromkeys(CLOCK, 0.0), **saved.get("clock", {})})
    if s.graph is not None and saved.get("graph_size", 0):  # the values the interrupted run was training on
        s.graph.rebuild(buffer.contents().first(saved["graph_size"]))
        s.graph.builds = saved["graph_builds"]
    if ctx.recorder is not None:  # the resumed run's CSV was cut back to the finished arms
        ckpt.replay_rows(ctx.recorder, s.rows)
    ctx.evaluator.env_steps = saved["eval_env_steps"]
    ctx.load_kept(saved.get("kept", {}))  # the selected snapshot so far: the policy file comes out the same
    ctx.restart_events[:] = saved["restart_events"]
    print(f"[rrt-ray] {ARM}: resuming the online loop from its checkpoint at update {learner.updates}, "
          f"{len(buffer):,} env steps", file=sys.stderr)
    return s
