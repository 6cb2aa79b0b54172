"""Compiled kernels of one lockstep step of the forest's rollouts (numba; the Python side is
explorer.py's `_step` and forest.py's `add_children`).

A step handles B rollouts (B = tree.rollout_batch, often 1): at a batch that small a numpy call costs
more than its arithmetic, and a step made of ~40 of them ran 2x slower than Algorithm 1's scalar code.
One compiled call per stage keeps the batch of one as fast, with one code path for every B; the kernels
write into arrays the caller holds (a numba function that returns a new array pays ~1 us to box it). The
arithmetic is Algorithm 1's own, row by row, in float64 (stored as float32 where the forest is float32).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def pick_actions(probs, tried, nodes, u, uniform, out):
    """An untried action per node, into out[:len(nodes)], from softmax(Q/tau) renormalised over the untried
    ones (uniformly over them where uniform[r]): the first untried action whose running sum passes u * total
    (u ~ U(0, 1), one per node); the last untried one where rounding lets none pass."""
    k, n = len(nodes), probs.shape[1]
    for r in range(k):
        i = nodes[r]
        total = 0.0
        for a in range(n):
            if not tried[i, a]:
                total += 1.0 if uniform[r] else np.float64(probs[i, a])
        x = u[r] * total
        run, pick = 0.0, -1
        for a in range(n):
            if tried[i, a]:
                continue
            pick = a
            run += 1.0 if uniform[r] else np.float64(probs[i, a])
            if x < run:
                break
        out[r] = pick


@njit(cache=True)
def embed(q, states, temperature, cosine, low, span, probs, feats):
    """softmax(Q/tau) and the feature of each row of q, into the first len(q) rows of probs and feats (float32):
    the feature is softmax(Q) at tau = 1 as a unit vector (cosine_softmax_q; softmax's normaliser cancels in
    it) or the state scaled by the bounds (euclidean_state)."""
    k, n = q.shape
    e = np.empty(n)
    for r in range(k):
        m = np.float64(q[r, 0])
        for a in range(1, n):
            m = max(m, np.float64(q[r, a]))
        z = 0.0
        for a in range(n):
            e[a] = math.exp((np.float64(q[r, a]) - m) / temperature)
            z += e[a]
        for a in range(n):
            probs[r, a] = e[a] / z
        if cosine:
            if temperature != 1.0:
                for a in range(n):
                    e[a] = math.exp(np.float64(q[r, a]) - m)
            sq = 0.0
            for a in range(n):
                sq += e[a] * e[a]
            norm = math.sqrt(sq)
            for a in range(n):
                feats[r, a] = e[a] / norm
        else:
            for j in range(states.shape[1]):
                feats[r, j] = (states[r, j] - low[j]) / span[j]


@njit(cache=True)
def link(first, parents, actions, states, obs, rewards, terminated, truncated, probs, features, version, sq_bias,
         invalid, state_a, obs_a, probs_a, parent_a, action_a, reward_a, terminated_a, truncated_a, elapsed_a,
         depth_a, root_a, version_a, tried_a, key_a):
    """Write children first.. (edges parents[j] --actions[j]--> first + j) into the forest's columns, key them
    (feature, -|feature|^2 for the Euclidean metric) and invalidate what can no longer be expanded: a child at
    an episode's end, a parent whose every action is now tried. Sequential: a parent may appear twice."""
    d = features.shape[1]
    for j in range(len(parents)):
        i, p, a = first + j, parents[j], actions[j]
        state_a[i] = states[j]
        obs_a[i] = obs[j]
        probs_a[i] = probs[j]
        parent_a[i] = p
        action_a[i] = a
        reward_a[i] = rewards[j]
        terminated_a[i] = terminated[j]
        truncated_a[i] = truncated[j]
        elapsed_a[i] = elapsed_a[p] + 1
        depth_a[i] = depth_a[p] + 1
        root_a[i] = root_a[p]
        version_a[i] = version
        if terminated[j] or truncated[j]:
            for c in range(d):
                key_a[i, c] = 0.0
            key_a[i, d] = -invalid
        else:
            for c in range(d):
                key_a[i, c] = features[j, c]
            row = key_a[i, :d]
            key_a[i, d] = -np.dot(row, row) if sq_bias else 0.0  # BLAS, as numpy's 1-D dot (Algorithm 1's code)
        tried_a[p, a] = True
        full = True
        for b in range(tried_a.shape[1]):
            full = full and tried_a[p, b]
        if full:
            for c in range(d):
                key_a[p, c] = 0.0
            key_a[p, d] = -invalid
