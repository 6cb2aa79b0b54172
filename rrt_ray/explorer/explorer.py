"""Algorithm 1 (paper §2.4): grow an RRT forest guided by a Q-network.

    while fewer than N transitions:
        target  <- a random state (or a point on the softmax simplex), embedded
        nearest <- argmax over valid nodes of similarity(feature(node), target), ties broken at random
        for K steps: take an untried action ~ softmax(Q/tau), add the child, stop at the episode's end
                     (tree.revisits = skip: also at a state the forest already held)
                     (tree.expand = all: also try every other untried action from the same restored
                      state, each a counted env step, then go on from the sampled action's child)
"""

from __future__ import annotations

import numpy as np

from rrt_ray.envs import BatchedEnv, make_env
from rrt_ray.explorer.ids import id_base
from rrt_ray.learner.network import NumpyQ, Weights
from rrt_ray.learner.threads import blas_pinned
from rrt_ray.tree import Forest, guidance
from rrt_ray.types import Transitions


REEMBED_CHUNK = 65536  # rows per Q forward when a weight sync re-embeds the forest


class Explorer:
    def __init__(self, *, env_cfg, tree_cfg, seed, weights: Weights, version: int = 0,
                 activation: str = "relu", reset_seed_limit: int = 1_000_000, goal_on_termination: bool = True):
        self.env = make_env(env_cfg)
        self.cfg = tree_cfg
        # rollout_batch > 1 steps its rollouts with the env's vectorised dynamics when it has them
        self._batched = tree_cfg.rollout_batch > 1 and isinstance(self.env, BatchedEnv) and self.env.batched
        self.rng = np.random.default_rng(seed)
        self.reset_seed_limit = reset_seed_limit  # evaluation seeds start here; training resets stay below
        self.goal_on_termination = goal_on_termination
        self.activation = activation
        self.low, self.high = self.env.state_low, self.env.state_high
        self._low, self._span = self.low.tolist(), (self.high - self.low).tolist()
        self.forest = Forest(state_dim=self.env.state_dim, obs_dim=self.env.obs_dim,
                             n_actions=self.env.n_actions, metric=tree_cfg.metric,
                             capacity=max(1024, tree_cfg.n_samples + tree_cfg.n_roots + 1),
                             score_dtype=tree_cfg.score_dtype,
                             id_base=id_base(seed), search=tree_cfg.search,
                             skip_revisits=tree_cfg.revisits == "skip")
        self._box = (self.low.copy(), self.high.copy(), 0)  # reachable_box targets: (lo, hi, nodes seen)
        self._targets = np.zeros((0, self.forest.feat_dim), np.float32)
        self._active: list[list[int]] = []  # [node, steps left] of unfinished rollouts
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
            self.forest.reembed(probs, self._features(q, probs, self.forest.state[: self.forest.n_nodes]))
            self.reembeds += 1

    def _features(self, q, probs, states):
        return guidance.features(self.cfg.metric, q, probs, states, self.low, self.high)

    def _embed(self, obs: np.ndarray, state: np.ndarray):
        q = self.q(obs[None])
        probs = guidance.softmax(q, self.cfg.temperature)
        return probs[0], self._features(q, probs, state[None])[0]

    # -- targets and roots -----------------------------------------------------------------------
    def _refill_targets(self) -> None:
        n = self.cfg.target_batch
        if self.cfg.target == "simplex":
            p = self.rng.dirichlet(np.ones(self.env.n_actions), size=n)
            self._targets = guidance.features("cosine_softmax_q", None, p, None)
            return
        if self.cfg.target == "reachable_box":
            lo, hi = self._reachable_box()
            states = self.rng.uniform(lo, hi, size=(n, self.env.state_dim))
        else:
            states = self.env.sample_states(n, self.rng)
        if self.cfg.metric == "euclidean_state":
            self._targets = self._features(None, None, states)
            return
        q = self.q(self.env.observe_many(states))
        self._targets = self._features(q, guidance.softmax(q, self.cfg.temperature), states)

    def _reachable_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The forest's state bounding box, widened by tree.target_margin of the env bounds' span and
        kept inside the env bounds: targets follow the region the forest can reach."""
        lo, hi, seen = self._box
        n = self.forest.n_nodes
        if n > seen:
            new = self.forest.state[seen:n]
            lo = new.min(0) if seen == 0 else np.minimum(lo, new.min(0))
            hi = new.max(0) if seen == 0 else np.maximum(hi, new.max(0))
            self._box = (lo, hi, n)
        margin = self.cfg.target_margin * (self.high - self.low)
        return np.maximum(lo - margin, self.low), np.minimum(hi + margin, self.high)

    def _next_target(self) -> np.ndarray:
        """The next random target's feature (drawn tree.target_batch at a time)."""
        if not len(self._targets):
            self._refill_targets()
        t, self._targets = self._targets[0], self._targets[1:]
        return t

    def _add_root(self) -> int:
        seed = int(self.rng.integers(0, self.reset_seed_limit))
        self.reset_seeds.append(seed)
        state, obs = self.env.reset(seed)
        probs, feat = self._embed(obs, state)
        return self.forest.add_root(state, obs, probs, feat, self.version)

    # -- Algorithm 1 ---------------------------------------------------------------------------
    def _start_rollout(self) -> list[int]:
        """tree.search = exact: one rollout start (the index starts them with `_start_rollouts`)."""
        target = self._next_target()
        node = self.forest.nearest(target, self.rng if self.cfg.tie_break == "random" else None)
        if node < 0:  # every node exhausted: the forest needs a fresh root
            self.extra_roots += 1
            node = self._add_root()
        return [node, self.cfg.rollout_k]

    def _start_rollouts(self, m: int) -> None:
        """tree.search = kdtree: start up to m rollouts with one batched search (`Forest.nearest_many`), the same
        starts as m calls of `_start_rollout` with the active rollouts' nodes hidden (here: excluded); stops
        early where a target finds no valid node."""
        if not len(self._targets):
            self._refill_targets()
        take = min(m, len(self._targets))
        targets, self._targets = self._targets[:take], self._targets[take:]
        rng = self.rng if self.cfg.tie_break == "random" else None
        nodes = self.forest.nearest_many(targets, rng, exclude=[r[0] for r in self._active])
        self._active.extend([node, self.cfg.rollout_k] for node in nodes)
        if len(nodes) < take:  # target len(nodes) found no valid node: it gets a fresh root, as in _start_rollout
            self._targets = np.concatenate((targets[len(nodes) + 1:], self._targets))
            self.extra_roots += 1
            self._active.append([self._add_root(), self.cfg.rollout_k])

    def _pick_action(self, node: int) -> int:
        # sample an untried action from softmax(Q/tau), renormalised over the untried ones: the first
        # untried action whose running sum passes u ~ U(0, total) (the arithmetic of `_pick_actions`)
        probs = self.forest.probs[node].tolist()
        tried = self.forest.tried[node].tolist()
        total = 0.0
        for p, t in zip(probs, tried):
            if not t:
                total += p
        u = self.rng.random() * total
        run, last = 0.0, 0
        for a, (p, t) in enumerate(zip(probs, tried)):
            if t:
                continue
            last = a
            run += p
            if u < run:
                return a
        return last  # rounding: the last untried action

    def _pick_actions(self, nodes: np.ndarray) -> np.ndarray:
        """`_pick_action` for several nodes with one draw of len(nodes) uniforms: the same actions, since a
        tried action adds 0.0 to the running sums and the generator yields the same numbers either way."""
        untried = ~self.forest.tried[nodes]
        run = np.cumsum(self.forest.probs[nodes].astype(np.float64) * untried, axis=1)
        u = self.rng.random(len(nodes)) * run[:, -1]
        passed = (u[:, None] < run) & untried
        last = untried.shape[1] - 1 - np.argmax(untried[:, ::-1], axis=1)
        return np.where(passed.any(axis=1), np.argmax(passed, axis=1), last)

    def grow(self, n: int) -> Transitions:
        """Add exactly n transitions to the forest and return them.

        With tree.rollout_batch = 1 this is Algorithm 1 step for step. With B > 1, B rollouts
        from B distinct nearest nodes advance in lockstep so their children share one batched
        Q forward; each target's nearest search then misses the other B-1 rollouts' newest nodes.
        """
        with blas_pinned():
            return self._grow(n)

    def _grow(self, n: int) -> Transitions:
        forest, env, B = self.forest, self.env, self.cfg.rollout_batch
        first = forest.n_nodes
        made = 0
        active = self._active
        while made < n:
            if len(active) < B and forest.index is not None:  # distinct start nodes: the index excludes
                while len(active) < B:                          # the ones already being expanded
                    self._start_rollouts(B - len(active))
            elif len(active) < B:  # the exact scan: hide them
                forest.hide([r[0] for r in active])
                while len(active) < B:
                    active.append(self._start_rollout())
                    if len(active) < B:
                        forest.hide([active[-1][0]])
                forest.unhide()
            budget = n - made
            if self._batched and min(len(active), budget) > 1:
                made += self._lockstep(active, budget)
                active[:] = [r for r in active if r[1] > 0]
                continue
            results = []  # (rollout it advances or None, node, action, step result)
            for rollout in active[:budget]:
                node = rollout[0]
                action = self._pick_action(node)
                actions = [action]
                if self.cfg.expand == "all":
                    actions += [a for a in np.flatnonzero(~forest.tried[node]).tolist() if a != action]
                for a in actions[: budget - len(results)]:
                    res = env.step_from(forest.state[node], int(forest.elapsed[node]), a)
                    results.append((rollout if a == action else None, node, a, res))
                if len(results) == budget:
                    break
            if len(results) == 1:  # Algorithm 1's own path: scalar maths beats numpy on 3 numbers
                res = results[0][3]
                p, f = guidance.embed_row(self.q(res.obs[None])[0].tolist(), res.state.tolist(),
                                          self.cfg.metric, self.cfg.temperature, self._low, self._span)
                probs, feats = (p,), (f,)
            else:
                obs = np.stack([r[3].obs for r in results])
                states = np.stack([r[3].state for r in results])
                q = self.q(obs)
                probs = guidance.softmax(q, self.cfg.temperature)
                feats = self._features(q, probs, states)
            for j, (rollout, node, action, res) in enumerate(results):
                child = forest.add_child(node, action, res.state, res.obs, res.reward, res.terminated,
                                         res.truncated, probs[j], feats[j], self.version)
                if rollout is None:
                    continue
                rollout[0] = child
                rollout[1] -= 1
                if res.terminated or res.truncated or forest.revisit[child]:
                    rollout[1] = 0
            made += len(results)
            active[:] = [r for r in active if r[1] > 0]  # unfinished rollouts resume on the next grow()
        self.env_steps += n
        return forest.transitions(first)

    def _lockstep(self, active: list[list[int]], budget: int) -> int:
        """One step of every active rollout (up to `budget` children) through the env's batched
        dynamics (`step_many`), one Q forward and one vectorised forest insert; returns the children made.
        The same children, in the same order, as the one-at-a-time path."""
        forest = self.forest
        starts = np.fromiter((r[0] for r in active[:budget]), np.int64)
        if self.cfg.expand == "all":  # a rollout adds a child per untried action: fewer rollouts fit the budget
            counts = (~forest.tried[starts]).sum(axis=1)
            starts = starts[: int(np.searchsorted(np.cumsum(counts), budget, side="left")) + 1]
        picks = self._pick_actions(starts).tolist()
        if self.cfg.expand != "all":
            movers, nodes, actions = active[: len(starts)], starts, np.asarray(picks, np.int64)
            return self._step_children(movers, nodes, actions)
        movers, nodes, actions = [], [], []  # movers: the rollout each child advances, or None
        for rollout, node, action in zip(active, starts.tolist(), picks):
            acts = [action] + [a for a in np.flatnonzero(~forest.tried[node]).tolist() if a != action]
            for a in acts[: budget - len(nodes)]:
                movers.append(rollout if a == action else None)
                nodes.append(node)
                actions.append(a)
        return self._step_children(movers, np.asarray(nodes, np.int64), np.asarray(actions, np.int64))

    def _step_children(self, movers: list, nodes_a: np.ndarray, actions_a: np.ndarray) -> int:
        """Step every (node, action) through the batched dynamics, embed and insert the children, and move
        each rollout in `movers` (None: a counterfactual child no rollout follows) to its child."""
        forest = self.forest
        res = self.env.step_many(forest.state[nodes_a], forest.elapsed[nodes_a], actions_a)
        q = self.q(res.obs)
        probs = guidance.softmax(q, self.cfg.temperature)
        feats = self._features(q, probs, res.state)
        children = forest.add_children(nodes_a, actions_a, res.state, res.obs, res.reward, res.terminated,
                                       res.truncated, probs, feats, self.version)
        done = (res.terminated | res.truncated | forest.revisit[children]).tolist()
        for rollout, child, end in zip(movers, children.tolist(), done):
            if rollout is not None:
                rollout[0] = child
                rollout[1] = 0 if end else rollout[1] - 1
        return len(nodes_a)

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
                "box": [self._box[0].copy(), self._box[1].copy(), self._box[2]]}

    def set_state(self, state: dict) -> None:
        self.forest.load_state_dict(state["forest"])
        self.rng.bit_generator.state = state["rng"]
        self._active = [list(r) for r in state["active"]]
        self._targets = state["targets"]
        self.env_steps = state["env_steps"]
        self.extra_roots = state["extra_roots"]
        self.reset_seeds = list(state["reset_seeds"])
        if "box" in state:
            lo, hi, seen = state["box"]
            self._box = (np.asarray(lo, np.float64), np.asarray(hi, np.float64), int(seen))


class _ZeroQ:
    """Q = 0 for every action: the rollout policy of a tree grown without a guide (uniform)."""

    def __init__(self, n_actions: int):
        self.n_actions = n_actions

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((len(obs), self.n_actions), np.float32)
