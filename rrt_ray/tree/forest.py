"""The RRT forest of Algorithm 1: preallocated numpy arrays that double when full.

Node i holds a hidden env state; every non-root node is exactly one transition
(parent[i] --action[i]--> i), so transitions are contiguous in node order. A node is *valid*
(may be chosen as nearest) while it is not terminal/truncated, has an untried action and, with
`skip_revisits`, holds a state no earlier node held (`revisit[i]`).
"""

from __future__ import annotations

import numpy as np

from rrt_ray.tree import guidance, step_kernels
from rrt_ray.tree.index import ExactScan, KDTreeIndex, NearestIndex
from rrt_ray.types import Transitions

SEARCHES = ("exact", "kdtree")
_GROWN = ("state", "obs", "probs", "key", "parent", "action", "reward", "terminated", "truncated",
          "elapsed", "depth", "tried", "version", "root", "revisit")


class Forest:
    def __init__(self, *, state_dim: int, obs_dim: int, n_actions: int, metric: str, capacity: int = 1024,
                 id_base: int = 0, search: str = "exact",
                 skip_revisits: bool = False):
        if metric not in guidance.METRICS:
            raise ValueError(f"tree.metric={metric!r}: allowed {', '.join(guidance.METRICS)}")
        if search not in SEARCHES:
            raise ValueError(f"tree.search={search!r}: allowed {', '.join(SEARCHES)}")
        self.metric = metric
        self.id_base = int(id_base)  # node ids in exported transitions: id_base + node index
        self.n_actions = n_actions
        self.feat_dim = guidance.feature_dim(metric, n_actions, state_dim)
        self.scale, self._sq_bias = guidance.score_params(metric)
        cap = max(int(capacity), 16)
        self.state = np.zeros((cap, state_dim), np.float64)
        self.obs = np.zeros((cap, obs_dim), np.float32)
        self.probs = np.zeros((cap, n_actions), np.float32)  # softmax(Q/tau): rollout policy
        # search key = [feature, -bias]: score = key @ [scale * q, 1]
        self.key = np.zeros((cap, self.feat_dim + 1), np.float32)
        self.parent = np.full(cap, -1, np.int32)
        self.action = np.full(cap, -1, np.int16)
        self.reward = np.zeros(cap, np.float32)
        self.terminated = np.zeros(cap, bool)
        self.truncated = np.zeros(cap, bool)
        self.elapsed = np.zeros(cap, np.int32)  # env steps since the episode's reset
        self.depth = np.zeros(cap, np.int32)
        self.tried = np.zeros((cap, n_actions), bool)
        self.version = np.zeros(cap, np.int32)
        self.root = np.zeros(cap, np.int32)
        self.revisit = np.zeros(cap, bool)  # the node's state was already in the forest when it was added
        self._known: set[bytes] | None = set() if skip_revisits else None  # states held, as bytes (skip_revisits)
        self.n_nodes = 0
        self.n_roots = 0
        self._query = np.zeros(self.feat_dim + 1, self.key.dtype)
        self._query[-1] = 1.0
        self._row = np.dtype((np.void, self.state.itemsize * state_dim))  # a state as one sortable value
        self._distinct = np.zeros(0, self._row)  # the distinct states of nodes [0, _distinct_upto), sorted
        self._distinct_upto = 0
        self.searches = 0
        self.tied_searches = 0  # searches whose best score was shared by several valid nodes
        self.tie_size_sum = 0
        # exact: one scan of every key per search (the reference); kdtree: the same answer, sublinear (index.py)
        self.search = search
        self.index: NearestIndex = KDTreeIndex(feat_dim=self.feat_dim, cosine=metric == "cosine_softmax_q") \
            if search == "kdtree" else ExactScan()

    # -- growth ------------------------------------------------------------------------------
    @property
    def capacity(self) -> int:
        return self.state.shape[0]

    @property
    def n_transitions(self) -> int:
        return self.n_nodes - self.n_roots

    def _reserve(self, k: int) -> int:
        """The first index of k new nodes (capacity doubled as often as needed)."""
        first = self.n_nodes
        if first + k > self.capacity:
            new = self.capacity
            while first + k > new:
                new *= 2
            for name in _GROWN:
                old = getattr(self, name)
                grown = np.zeros((new,) + old.shape[1:], old.dtype)
                if name in ("parent", "action"):
                    grown.fill(-1)
                grown[:first] = old[:first]
                setattr(self, name, grown)
        self.n_nodes = first + k
        return first

    def _set_key(self, i: int, feature: np.ndarray) -> None:
        row = self.key[i]
        row[:-1] = feature
        row[-1] = -float(row[:-1] @ row[:-1]) if self._sq_bias else 0.0

    def _invalidate(self, i: int) -> None:
        self.key[i] = 0.0
        self.key[i, -1] = -guidance.INVALID_BIAS

    def add_root(self, state, obs, probs, feature, version: int = 0) -> int:
        i = self._reserve(1)
        self.state[i], self.obs[i], self.probs[i] = state, obs, probs
        self.root[i] = self.n_roots
        self.version[i] = version
        self.n_roots += 1
        self._set_key(i, feature)
        self._mark_revisits(np.array([i]))
        return i

    def _mark_revisits(self, idx: np.ndarray) -> None:
        """skip_revisits: flag and invalidate the new nodes whose state an earlier node (or an earlier one of
        these) already holds."""
        if self._known is None:
            return
        rows = np.ascontiguousarray(self.state[idx] + 0.0)  # -0.0 is 0.0
        for i, row in zip(idx.tolist(), rows):
            b = row.tobytes()
            if b in self._known:
                self.revisit[i] = True
                self._invalidate(i)
            else:
                self._known.add(b)

    def add_children(self, parents: np.ndarray, actions: np.ndarray, states, obs, rewards, terminated,
                     truncated, probs, features, version: int) -> np.ndarray:
        """k edges parents[j] --actions[j]--> a new node; a parent may appear more than once
        (tree.expand = all), a new child is never a parent here. Returns the children's indices: consecutive,
        as a range."""
        k = len(parents)
        first = self._reserve(k)
        step_kernels.link(first, parents, actions, states, obs, rewards, terminated, truncated, probs, features,
                          version, self._sq_bias, guidance.INVALID_BIAS, self.state, self.obs, self.probs,
                          self.parent, self.action, self.reward, self.terminated, self.truncated, self.elapsed,
                          self.depth, self.root, self.version, self.tried, self.key)
        if self._known is not None:
            self._mark_revisits(np.arange(first, first + k))
        return range(first, first + k)

    def mark_tried(self, node: int, action: int) -> None:
        """Count an action as tried at a node without a child (tree.inert_try_rate skipped it); a node with
        nothing left to try is no longer valid."""
        self.tried[node, action] = True
        if self.tried[node].all():
            self._invalidate(node)

    def reopen(self, nodes: np.ndarray, features: np.ndarray) -> np.ndarray:
        """Nodes given an untried action again (tree.inert_try_rate: a skipped action turned out to move a state):
        each is keyed with its feature where it is valid now, and the search index is rebuilt. Returns the nodes
        now valid."""
        valid = self._valid(nodes)
        for i, feature in zip(nodes[valid].tolist(), features[valid]):
            self._set_key(i, feature)
        self.index.reset()
        return nodes[valid]

    # -- search ------------------------------------------------------------------------------
    def valid_mask(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        stop = self.n_nodes if stop is None else stop
        return self._valid(slice(start, stop))

    def _valid(self, idx) -> np.ndarray:
        """The module docstring's validity of the nodes `idx` (a slice or an index array)."""
        return ~(self.terminated[idx] | self.truncated[idx] | self.tried[idx].all(axis=1) | self.revisit[idx])

    def scores(self, target_feature: np.ndarray) -> np.ndarray:
        """Every node's float32 score against the target (the exact scan's; invalid nodes ~ -1e30)."""
        q = self._query
        q[:-1] = target_feature
        q[:-1] *= self.scale
        return self.key[: self.n_nodes] @ q

    def nearest_many(self, targets: np.ndarray, rng: np.random.Generator, exclude=()) -> list[int]:
        """The valid node that maximises the metric's score against each target in turn, never a node in
        `exclude` nor one picked for an earlier target; stops before the first target that has no valid node
        left (the caller adds a root), so the list may be shorter than the targets (tree.search: index.py).

        Equal best scores are broken uniformly at random with `rng` (argmax alone would take the
        oldest node, and saturated features tie often: the forest then grows oldest-node-first).
        """

        def tie_break(tied: np.ndarray) -> int:
            self.tied_searches += 1
            self.tie_size_sum += tied.size
            return int(tied[rng.integers(tied.size)])

        picked = self.index.nearest_many(self, targets, tie_break, exclude)
        self.searches += len(picked)
        return picked

    def untried_probs(self, i: int) -> np.ndarray:
        p = self.probs[i] * ~self.tried[i]
        return p / p.sum()

    def reembed(self, probs: np.ndarray, features: np.ndarray) -> None:
        """Replace every node's softmax-Q and feature (after new weights), keeping validity."""
        n = self.n_nodes
        self.probs[:n] = probs
        self.key[:n, :-1] = features
        self.key[:n, -1] = -(features * features).sum(1) if self._sq_bias else 0.0
        invalid = ~self.valid_mask()
        self.key[:n][invalid] = 0.0
        self.key[:n, -1][invalid] = -guidance.INVALID_BIAS
        self.index.reset()

    # -- export ------------------------------------------------------------------------------
    def transitions(self, start: int = 0, stop: int | None = None) -> Transitions:
        """Edges into nodes [start, stop) that are not roots."""
        stop = self.n_nodes if stop is None else stop
        idx = np.arange(start, stop)
        idx = idx[self.parent[idx] >= 0]
        par = self.parent[idx]
        return Transitions(
            obs=self.obs[par].copy(),
            action=self.action[idx].astype(np.int64),
            reward=self.reward[idx].copy(),
            next_obs=self.obs[idx].copy(),
            terminated=self.terminated[idx].copy(),
            truncated=self.truncated[idx].copy(),
            weights_version=self.version[idx].copy(),
            node=self.id_base + idx.astype(np.int64),
            parent=self.id_base + par.astype(np.int64),
        )

    def stats(self, goal_on_termination: bool) -> dict[str, float]:
        n = self.n_nodes
        t = self.n_transitions
        children = np.bincount(self.parent[:n][self.parent[:n] >= 0], minlength=n)
        expanded = children[children > 0]
        goal = int(self.terminated[:n].sum()) if goal_on_termination else 0
        distinct = self.distinct_states()
        return {
            "tree/nodes": float(n),
            "tree/transitions": float(t),
            "tree/roots": float(self.n_roots),
            "tree/depth_max": float(self.depth[:n].max()) if n else 0.0,
            "tree/depth_mean": float(self.depth[:n].mean()) if n else 0.0,
            "tree/branching_mean": float(expanded.mean()) if expanded.size else 0.0,
            "tree/distinct_states": float(distinct),
            "tree/terminal_transitions": float(self.terminated[:n].sum()),
            "tree/truncated_transitions": float(self.truncated[:n].sum()),
            "tree/goal_transitions": float(goal),
            "tree/winning_sample_ratio": goal / t if t else 0.0,
            "tree/valid_nodes": float(self.valid_mask().sum()),
            "tree/tied_search_ratio": self.tied_searches / self.searches if self.searches else 0.0,
            "tree/tie_size_mean": self.tie_size_sum / self.tied_searches if self.tied_searches else 0.0,
        }

    def distinct_states(self) -> int:
        """How many nodes hold distinct states, kept up to date incrementally: stats() runs after every grow,
        and a full np.unique over a million states each time would cost more than the growth."""
        if self._known is not None:  # skip_revisits already holds the set of distinct states
            return len(self._known)
        n = self.n_nodes
        if self._distinct_upto < n:
            new = np.ascontiguousarray(self.state[self._distinct_upto:n] + 0.0)  # -0.0 counts as 0.0
            rows = np.unique(new.view(self._row).ravel())
            old = self._distinct
            pos = np.searchsorted(old, rows)
            fresh = np.ones(len(rows), bool)
            if len(old):
                fresh = (pos == len(old)) | (old[np.minimum(pos, len(old) - 1)] != rows)
            self._distinct = np.insert(old, pos[fresh], rows[fresh])
            self._distinct_upto = n
        return len(self._distinct)

    def nbytes(self) -> int:
        """Bytes of the node arrays (the first n_nodes rows) and of the search index."""
        arrays = sum(getattr(self, name)[: self.n_nodes].nbytes for name in _GROWN) + self._distinct.nbytes
        return arrays + self.index.nbytes()

    def state_dict(self) -> dict[str, np.ndarray]:
        d = {name: getattr(self, name)[: self.n_nodes].copy() for name in _GROWN}
        d["n_roots"] = np.array(self.n_roots)
        d["search_counts"] = np.array([self.searches, self.tied_searches, self.tie_size_sum])
        return d

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        n = int(d["state"].shape[0])
        self.n_nodes = 0
        self._reserve(n)
        for name in _GROWN:
            if name in d or name != "revisit":  # checkpoints from before skip_revisits have no revisit flags
                getattr(self, name)[:n] = d[name]
        self.n_nodes, self.n_roots = n, int(d["n_roots"])
        self._distinct, self._distinct_upto = np.zeros(0, self._row), 0
        if self._known is not None:
            self._known = {row.tobytes() for row in np.ascontiguousarray(self.state[:n] + 0.0)}
        if "search_counts" in d:
            self.searches, self.tied_searches, self.tie_size_sum = (int(v) for v in d["search_counts"])
        self.index.reset()
