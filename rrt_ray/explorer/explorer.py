"""Algorithm 1 (paper §2.4): grow an RRT forest guided by a Q-network.

    while fewer than N transitions:
        target  <- a random state, embedded
        nearest <- argmax over valid nodes of similarity(feature(node), target), ties broken at random
        for K steps: take an untried action ~ softmax(Q/tau) (uniform in a tree.uniform_share of rollouts),
                     add the child, stop at the episode's end
                     (tree.revisits = skip: also at a state the forest already held)
                     (tree.expand = all: also try every other untried action from the same restored
                      state, each a counted env step, then go on from the sampled action's child;
                      tree.inert_try_rate < 1: an inert action, one the env declares can never change its
                      state or else one that never did in this forest, is tried at that rate)
"""

from __future__ import annotations

from collections import deque

import numpy as np

from rrt_ray.envs import BatchedEnv, BatchStep, make_env
from rrt_ray.explorer.ids import id_base
from rrt_ray.learner.numpy_q import NumpyQ, Weights
from rrt_ray.learner.threads import blas_pinned
from rrt_ray.tree import Forest, guidance, step_kernels
from rrt_ray.types import Transitions


REEMBED_CHUNK = 65536  # rows per Q forward when a weight sync re-embeds the forest


class Explorer:
    def __init__(self, *, env_cfg, tree_cfg, seed, weights: Weights, version: int = 0,
                 activation: str = "relu", reset_seed_limit: int = 1_000_000, goal_on_termination: bool = True):
        self.env = make_env(env_cfg)
        self.cfg = tree_cfg
        # rollout_batch > 1 steps its rollouts with the env's vectorised dynamics when it has them (B = 1:
        # step_from, whose float64 arithmetic the batched dynamics match to 1e-12, not bit for bit)
        self._batched = tree_cfg.rollout_batch > 1 and isinstance(self.env, BatchedEnv) and self.env.batched
        self.rng = np.random.default_rng(seed)
        self.reset_seed_limit = reset_seed_limit  # evaluation seeds start here; training resets stay below
        self.goal_on_termination = goal_on_termination
        self.activation = activation
        self.low, self.high = self.env.state_low, self.env.state_high
        self._span = np.asarray(self.high - self.low, np.float64)
        # read once per step: the config's attributes, and buffers the one-at-a-time step writes its rows into
        self._temperature = float(tree_cfg.temperature)
        self._uniform_share = float(tree_cfg.uniform_share)
        self._cosine = tree_cfg.metric == "cosine_softmax_q"
        self._expand_all = tree_cfg.expand == "all"
        self._inert_rate = float(tree_cfg.inert_try_rate)
        declared = getattr(self.env, "inert_actions", None) if tree_cfg.inert_actions == "declared" else None
        # the env's own no-ops (nothing to find, nothing to give back), or None: learnt from the children's states
        self._declared = None if declared is None else np.isin(np.arange(self.env.n_actions), declared)
        self._stepped_any = np.zeros(self.env.n_actions, bool)  # per action: made a child in this forest
        self._moved_any = np.zeros(self.env.n_actions, bool)  # per action: made a child unlike its parent
        self._skipped: list[list[int]] = [[] for _ in range(self.env.n_actions)]  # per inert action: nodes that skipped it
        self._pending: deque[int] = deque()  # nodes given back a skipped action, to expand before any random target
        rows = tree_cfg.rollout_batch * (self.env.n_actions if self._expand_all else 1)  # a step's children, at most
        self._stepped = _step_buffers(self.env, rows)
        self._picks = np.zeros(tree_cfg.rollout_batch, np.int64)
        self.forest = Forest(state_dim=self.env.state_dim, obs_dim=self.env.obs_dim,
                             n_actions=self.env.n_actions, metric=tree_cfg.metric,
                             capacity=max(1024, tree_cfg.n_samples + tree_cfg.n_roots + 1),
                             id_base=id_base(seed), search=tree_cfg.search,
                             skip_revisits=tree_cfg.revisits == "skip")
        self._targets = np.zeros((0, self.forest.feat_dim), np.float32)
        self._probs = np.zeros((rows, self.env.n_actions), np.float32)  # the children's embedding (_step)
        self._feats = np.zeros((rows, self.forest.feat_dim), np.float32)
        self._active: list[list[int]] = []  # [node, steps left, uniform] of unfinished rollouts
        self.env_steps = 0
        self.extra_roots = 0
        self.reembeds = 0
        self.reset_seeds: list[int] = []
        with blas_pinned():
            self.set_weights(version, weights)
            for _ in range(tree_cfg.n_roots):
                self._add_root()

    # -- weights -------------------------------------------------------------------------------
    def set_weights(self, version: int, weights: Weights | None) -> None:
        """Adopt new Q weights and re-embed the whole forest in one batched forward pass.

        `weights=None` means no guide: Q = 0, a uniform rollout policy (for euclidean_state forests).
        numpy's BLAS runs at one thread here and in grow() (`blas_pinned`).
        """
        with blas_pinned():
            self._set_weights(version, weights)

    def _set_weights(self, version: int, weights: Weights | None) -> None:
        self.version = int(version)
        self.q = NumpyQ(weights, self.activation) if weights is not None else _ZeroQ(self.env.n_actions)
        self._targets = self._targets[:0]
        if self.forest.n_nodes:
            obs = self.forest.obs[: self.forest.n_nodes]
            # in chunks: a million-node forest's [N, 256] activations would not stay in cache
            q = np.concatenate([self.q(obs[i:i + REEMBED_CHUNK]) for i in range(0, len(obs), REEMBED_CHUNK)])
            probs = guidance.softmax(q, self.cfg.temperature)
            self.forest.reembed(probs, self._features(q, self.forest.state[: self.forest.n_nodes]))
            self.reembeds += 1

    def _features(self, q, states):
        return guidance.features(self.cfg.metric, q, states, self.low, self.high)

    # -- targets and roots -----------------------------------------------------------------------
    def _refill_targets(self) -> None:
        states = self.env.sample_states(self.cfg.target_batch, self.rng)
        q = None if self.cfg.metric == "euclidean_state" else self.q(self.env.observe_many(states))
        self._targets = self._features(q, states)

    def _add_root(self) -> int:
        seed = int(self.rng.integers(0, self.reset_seed_limit))
        self.reset_seeds.append(seed)
        state, obs = self.env.reset(seed)
        q = self.q(obs[None])  # embedded as the forest is re-embedded after a weight sync (numpy, float32)
        probs, feat = guidance.softmax(q, self.cfg.temperature), self._features(q, state[None])
        return self.forest.add_root(state, obs, probs[0], feat[0], self.version)

    # -- Algorithm 1 ---------------------------------------------------------------------------
    def grow(self, n: int) -> Transitions:
        """Add exactly n transitions to the forest and return them.

        B = tree.rollout_batch rollouts from B distinct nearest nodes advance in lockstep, so their
        children share one batched Q forward and one insert; with B = 1 this is Algorithm 1 step for step.
        With B > 1 each target's nearest search misses the other B-1 rollouts' newest nodes.
        """
        with blas_pinned():
            forest, B = self.forest, self.cfg.rollout_batch
            first = forest.n_nodes
            made = 0
            while made < n:
                while len(self._active) < B:
                    self._start_rollouts(B - len(self._active))
                made += self._step(n - made)
                self._active = [r for r in self._active if r[1] > 0]  # unfinished ones resume on the next grow()
            self.env_steps += n
            return forest.transitions(first)

    def _start_rollouts(self, m: int) -> None:
        """Start up to m rollouts with one batched search (`Forest.nearest_many`): the nearest valid nodes of
        the next m random targets, never a node another rollout is expanding nor one picked for an earlier
        target. Stops at the first target that finds no valid node: every node is exhausted, so that target
        gets a fresh root."""
        while self._pending and m > 0:  # nodes given back an action (_reopen) come before any random target
            node = self._pending.popleft()
            if self.forest.valid_mask(node, node + 1)[0] and all(r[0] != node for r in self._active):
                self._active.append([node, self.cfg.rollout_k, self._uniform()])
                m -= 1
        if m <= 0:
            return
        if not len(self._targets):
            self._refill_targets()
        take = min(m, len(self._targets))
        targets, self._targets = self._targets[:take], self._targets[take:]
        nodes = self.forest.nearest_many(targets, self.rng, exclude=[r[0] for r in self._active])
        self._active.extend([node, self.cfg.rollout_k, self._uniform()] for node in nodes)
        if len(nodes) < take:  # the targets after the one that found nothing are kept for later
            self._targets = np.concatenate((targets[len(nodes) + 1:], self._targets))
            self.extra_roots += 1
            self._active.append([self._add_root(), self.cfg.rollout_k, self._uniform()])

    def _uniform(self) -> int:
        """1 for a rollout that ignores the guide (tree.uniform_share); draws nothing at share 0 (the paper's stream)."""
        return int(self._uniform_share > 0 and self.rng.random() < self._uniform_share)

    def _step(self, budget: int) -> int:
        """One step of every active rollout (up to `budget` children): pick the actions (an untried one per
        node from softmax(Q/tau) renormalised over the untried ones, one uniform per node), step them (the
        env's batched dynamics where it has them), embed the children with one Q forward (softmax(Q/tau) and
        the feature: the values of guidance.softmax / features, which embed targets and re-embed the forest in
        bulk), insert them with one `add_children`, and move each rollout to its child. Returns the children
        made. Each stage is one compiled call (step_kernels), at B = 1 as at B = 64."""
        forest, active = self.forest, self._active
        starts = np.fromiter((r[0] for r in active[:budget]), np.int64)
        if self._expand_all:  # a rollout adds a child per untried action: fewer rollouts fit the budget
            counts = (~forest.tried[starts]).sum(axis=1)
            starts = starts[: int(np.searchsorted(np.cumsum(counts), budget, side="left")) + 1]
        picks = self._picks[: len(starts)]
        uniform = np.fromiter((r[2] for r in active[: len(starts)]), np.bool_, len(starts))
        step_kernels.pick_actions(forest.probs, forest.tried, starts, self.rng.random(len(starts)), uniform, picks)
        if self._expand_all:  # the sampled action first, then the node's other untried ones
            movers, nodes, actions = [], [], []  # movers: the rollout each child advances, or None
            for rollout, node, action in zip(active, starts.tolist(), picks.tolist()):
                acts = [action] + [a for a in np.flatnonzero(~forest.tried[node]).tolist() if a != action]
                if self._inert_rate < 1:
                    acts, action = self._skip_inert(node, acts, action)
                    if action < 0:  # every untried action skipped: the node is spent, its rollout ends
                        rollout[1] = 0
                        continue
                for a in acts[: budget - len(nodes)]:
                    movers.append(rollout if a == action else None)
                    nodes.append(node)
                    actions.append(a)
            nodes, actions = np.asarray(nodes, np.int64), np.asarray(actions, np.int64)
        else:
            movers, nodes, actions = active[: len(starts)], starts, picks
        if self._batched and min(len(active), budget) > 1:
            res = self.env.step_many(forest.state[nodes], forest.elapsed[nodes], actions)
        else:  # one at a time: the only per-child part
            res = self._step_each(nodes.tolist(), actions.tolist())
        k = len(nodes)
        probs, feats = self._probs[:k], self._feats[:k]
        step_kernels.embed(self.q(res.obs), res.state, self._temperature, self._cosine, self.low, self._span,
                           probs, feats)
        found = None
        if self._inert_rate < 1 and self._declared is None:  # an action that moved any state is never skipped again
            self._stepped_any[actions] = True
            moved = np.zeros_like(self._moved_any)
            moved[actions[(res.state != forest.state[nodes]).any(axis=1)]] = True
            found, self._moved_any = moved & ~self._moved_any, self._moved_any | moved
        children = forest.add_children(nodes, actions, res.state, res.obs, res.reward, res.terminated,
                                       res.truncated, probs, feats, self.version)
        if found is not None and found.any():
            self._reopen(np.flatnonzero(found))
        done = (res.terminated | res.truncated | forest.revisit[children.start:children.stop]).tolist()
        for rollout, child, end in zip(movers, children, done):
            if rollout is not None:
                rollout[0] = child
                rollout[1] = 0 if end else rollout[1] - 1
        return len(nodes)

    def _skip_inert(self, node: int, acts: list[int], action: int) -> tuple[list[int], int]:
        """tree.inert_try_rate: keep each inert action (declared by the env, or else stepped before and never moved
        a state) with that chance, mark the others tried with no env step. Returns the kept actions, the rollout's
        own first (the sampled one if kept, else one drawn from the guide's probabilities over the kept), and -1
        as the rollout's action when none is kept."""
        learnt = self._declared is None
        inert = self._stepped_any & ~self._moved_any if learnt else self._declared
        kept = [a for a in acts if not inert[a] or self.rng.random() < self._inert_rate]
        for a in acts:
            if a not in kept:
                self.forest.mark_tried(node, a)
                if learnt:  # a declared one never moves: nothing to give back
                    self._skipped[a].append(node)
        if not kept:
            return kept, -1
        if action not in kept:
            p = self.forest.probs[node, kept].astype(np.float64)
            action = kept[int(self.rng.choice(len(kept), p=p / p.sum()))]
            kept.remove(action)
            kept.insert(0, action)
        return kept, action

    def _reopen(self, actions: np.ndarray) -> None:
        """Actions that just moved a state for the first time: the nodes that skipped them try them after all
        (they are untried again, valid where nothing else bars them, and the next rollouts start from them), so a
        rare effect found late (a key picked up in the tenth layout) is not missing from the states expanded
        before."""
        nodes = np.unique(np.concatenate([np.asarray(self._skipped[a], np.int64) for a in actions]))
        for a in actions.tolist():
            self.forest.tried[self._skipped[a], a] = False
            self._skipped[a] = []
        if len(nodes):
            f = self.forest
            q = self.q(f.obs[nodes])
            # first in line for the next rollouts: a random target would reach few of them before the budget ends
            self._pending.extend(f.reopen(nodes, self._features(q, f.state[nodes])).tolist())

    def _step_each(self, nodes: list[int], actions: list[int]) -> BatchStep:
        """`env.step_many` for an env without batched dynamics (or a batch of one): step_from row by row, into
        reused buffers (add_children copies them into the forest before the next step)."""
        state, elapsed, step_from, buf = self.forest.state, self.forest.elapsed, self.env.step_from, self._stepped
        for j, (node, action) in enumerate(zip(nodes, actions)):
            # a forest row, not a copy: step_from never keeps nor changes the array it is handed
            buf.state[j], buf.obs[j], buf.reward[j], buf.terminated[j], buf.truncated[j] = \
                step_from(state[node], int(elapsed[node]), action)
        k = len(nodes)
        return buf if k == len(buf.reward) else BatchStep(*(column[:k] for column in buf))

    def stats(self) -> dict[str, float]:
        s = self.forest.stats(self.goal_on_termination)
        s["tree/extra_roots"] = float(self.extra_roots)
        s["tree/reembeds"] = float(self.reembeds)
        s["tree/bytes_per_node"] = self.forest.nbytes() / max(self.forest.n_nodes, 1)
        return s

    # -- checkpointing ---------------------------------------------------------------------------
    def get_state(self) -> dict:
        return {"forest": self.forest.state_dict(), "rng": self.rng.bit_generator.state,
                "active": [list(r) for r in self._active], "targets": self._targets.copy(), "env_steps": self.env_steps,
                "extra_roots": self.extra_roots, "reset_seeds": list(self.reset_seeds),
                "inert": np.stack([self._stepped_any, self._moved_any]),
                "skipped": [np.asarray(nodes, np.int64) for nodes in self._skipped],
                "pending": np.asarray(list(self._pending), np.int64)}

    def set_state(self, state: dict) -> None:
        self.forest.load_state_dict(state["forest"])
        self.rng.bit_generator.state = state["rng"]
        self._active = [[*r, 0][:3] for r in state["active"]]  # a checkpoint from before uniform_share: guided
        self._targets = state["targets"]
        self.env_steps = state["env_steps"]
        self.extra_roots = state["extra_roots"]
        self.reset_seeds = list(state["reset_seeds"])
        for seed in self.reset_seeds:  # the env's own record of the roots (MiniGrid draws its targets' layouts from it)
            self.env.reset(seed)
        if "inert" in state:  # checkpoints from before tree.inert_try_rate: nothing learnt yet
            self._stepped_any, self._moved_any = (row.copy() for row in state["inert"])
            self._skipped = [np.asarray(nodes).tolist() for nodes in state.get("skipped", self._skipped)]
            self._pending = deque(np.asarray(state.get("pending", list(self._pending)), np.int64).tolist())


class _ZeroQ:
    """Q = 0 for every action: the rollout policy of a tree grown without a guide (uniform)."""

    def __init__(self, n_actions: int):
        self.n_actions = n_actions

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((len(obs), self.n_actions), np.float32)


def _step_buffers(env, rows: int) -> BatchStep:
    """Room for `rows` step results (a lockstep step's children: B, or B * n_actions with tree.expand = all)."""
    return BatchStep(np.zeros((rows, env.state_dim)), np.zeros((rows, env.obs_dim), np.float32), np.zeros(rows),
                     np.zeros(rows, bool), np.zeros(rows, bool))
