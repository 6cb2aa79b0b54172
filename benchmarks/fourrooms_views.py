"""Can a network act in FourRooms layouts it never saw, given perfect labels? (docs/learning.md item 12)

For L layouts (reset seeds 0..L-1) every reachable state (cell x direction) gets its exact optimal actions by value
iteration over the layout's moves (left, right, forward, by the adapter's own `step_many`); a [256, 256] MLP is trained by cross-entropy on them
(behaviour cloning of the exact policy), then acts greedily from the start of 100 unseen layouts (the evaluator's
test seeds, 1,000,000 + i), 100 steps each. Two inputs: the adapter's observation (`planes`: wall, goal and agent
planes of the whole grid and the direction one-hot, what every arm sees) and an egocentric view (`ego`: the wall and
goal planes re-centred on the agent and turned so that it faces one way: `network.input_features: egocentric`).
A second score adds the agent's own
history (each (state, action) the episode already took costs 1 logit), no model of the env. It indicates what a
learner on a forest that exhausts L layouts could get from those labels.

    python benchmarks/fourrooms_views.py --view planes ego --layouts 16 64 --updates 6000
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torch import nn

from rrt_ray.envs.minigrid import MiniGridRestorable
from rrt_ray.learner.egocentric import egocentric

TEST_SEED_BASE = 1_000_000  # the evaluator's test seeds
GAMMA = 0.99


class ExactLayout:
    """One layout's states (x, y, dir), their moves under left/right/forward (-1: into the goal), and the exact
    optimal actions."""

    def __init__(self, env: MiniGridRestorable, seed: int):
        lay = env.layout(seed)
        self.seed, self.lay = seed, lay
        w = env.width
        free = [(x, y) for x in range(1, w - 1) for y in range(1, w - 1) if not lay.wall[x, y] and (x, y) != lay.goal]
        self.keys = [(x, y, d) for (x, y) in free for d in range(4)]
        self.index = {k: i for i, k in enumerate(self.keys)}
        n = len(self.keys)
        self.states = np.array([(seed, x, y, d) for (x, y, d) in self.keys], np.float64)
        # the moves are the adapter's own (MiniGrid's step, vectorised): left, right, forward from every state
        moved = env.step_many(np.repeat(self.states, 3, axis=0), np.zeros(3 * n, np.int64), np.tile(np.arange(3), n))
        self.next = np.array([self.index.get(tuple(int(v) for v in row[1:4]), -1) for row in moved.state]
                             ).reshape(n, 3)
        self.next[moved.terminated.reshape(n, 3)] = -1  # into the goal
        to_go = np.full(n + 1, np.inf)
        to_go[n] = 0.0  # index n: the goal
        nxt = np.where(self.next < 0, n, self.next)
        for _ in range(4 * n):
            new = np.minimum(to_go[:n], 1 + to_go[nxt].min(1))
            if np.array_equal(new, to_go[:n]):
                break
            to_go[:n] = new
        steps = 1 + to_go[nxt]
        # the exact Q at gamma 0.99 with reward 1 at the goal, for every action (pickup, drop, toggle, done: stay)
        stay = np.broadcast_to(GAMMA ** (1 + to_go[:n, None]), (n, env.n_actions - 3))
        self.q = np.concatenate([GAMMA ** (steps - 1), stay], 1).astype(np.float32)
        self.optimal = (steps == steps.min(1, keepdims=True)) & np.isfinite(steps)  # (n, 3)
        self.start = self.index[tuple(int(v) for v in lay.start[1:4])]


def check_labels(layout: ExactLayout) -> None:
    """The labels are a policy: their first optimal action walks from the start into the goal."""
    s = layout.start
    for _ in range(len(layout.keys)):
        s = int(layout.next[s, int(np.argmax(layout.optimal[s]))])
        if s < 0:
            return
    raise AssertionError(f"layout {layout.seed}: the optimal actions never reach the goal")


def observations(env: MiniGridRestorable, layout: ExactLayout, view: str) -> np.ndarray:
    planes = env.observe_many(layout.states).astype(np.float32)
    return egocentric(planes, env.grid_spec) if view == "ego" else planes


def episode(layout: ExactLayout, logp: np.ndarray, beta: float, max_steps: int) -> bool:
    """One episode from the layout's start, acting by argmax of logp minus beta times the episode's own count of
    each (state, action) already taken; True if it reaches the goal."""
    s, taken = layout.start, {}
    for _ in range(max_steps):
        a = int(np.argmax(logp[s] - beta * np.array([taken.get((s, b), 0) for b in range(logp.shape[1])])))
        taken[(s, a)] = taken.get((s, a), 0) + 1
        if a >= 3:  # pickup, drop, toggle, done: nothing changes in FourRooms
            continue
        if layout.next[s, a] < 0:
            return True
        s = int(layout.next[s, a])
    return False


def score(net: nn.Module, env: MiniGridRestorable, view: str, betas: tuple[float, ...], n_test: int
          ) -> tuple[list[float], float]:
    """(success rate from the unseen layouts' starts for each beta, share of states whose greedy action is
    optimal)."""
    wins, optimal, states = [0] * len(betas), 0, 0
    for seed in range(TEST_SEED_BASE, TEST_SEED_BASE + n_test):
        layout = ExactLayout(env, seed)
        with torch.no_grad():
            logp = torch.log_softmax(net(torch.from_numpy(observations(env, layout, view))), 1).numpy()
        greedy = logp.argmax(1)
        optimal += int((layout.optimal[np.arange(len(greedy)), np.minimum(greedy, 2)] & (greedy < 3)).sum())
        states += len(greedy)
        for k, beta in enumerate(betas):
            wins[k] += episode(layout, logp, beta, env.max_steps)
    return [w / n_test for w in wins], optimal / states


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--view", nargs="+", choices=["planes", "ego"], default=["planes", "ego"])
    p.add_argument("--layouts", nargs="+", type=int, default=[16, 64])
    p.add_argument("--updates", type=int, default=6000)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--test-layouts", type=int, default=100)
    p.add_argument("--loss", choices=["ce", "mse"], default="ce",
                   help="ce: classify the optimal actions; mse: regress the exact Q (gamma 0.99, reward 1 at the goal)")
    args = p.parse_args()
    torch.set_num_threads(1)
    env = MiniGridRestorable("MiniGrid-FourRooms-v0")
    check_labels(ExactLayout(env, 0))
    print(f"loss: {args.loss}")
    print("| view | layouts | states | updates | test success (greedy) | with the episode's action counts | "
          "optimal-action share | s |\n|---|---|---|---|---|---|---|---|", flush=True)
    for view in args.view:
        for n_layouts in args.layouts:
            t0 = time.time()
            layouts = [ExactLayout(env, seed) for seed in range(n_layouts)]
            x = torch.from_numpy(np.concatenate([observations(env, lay, view) for lay in layouts]))
            labels = np.concatenate([lay.optimal for lay in layouts]).astype(np.float32)
            y = np.zeros((len(labels), env.n_actions), np.float32)
            y[:, :3] = labels / labels.sum(1, keepdims=True)  # every optimal action alike
            y = torch.from_numpy(y)
            q = torch.from_numpy(np.concatenate([lay.q for lay in layouts]))
            torch.manual_seed(args.seed)
            net = nn.Sequential(nn.Linear(x.shape[1], 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(),
                                nn.Linear(256, env.n_actions))
            opt = torch.optim.Adam(net.parameters(), 1e-3)
            gen = torch.Generator().manual_seed(args.seed)
            for _ in range(args.updates):
                i = torch.randint(len(x), (args.batch,), generator=gen)
                out = net(x[i])
                loss = -(y[i] * torch.log_softmax(out, 1)).sum(1).mean() if args.loss == "ce" else \
                    ((out - q[i]) ** 2).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
            (greedy, counted), share = score(net, env, view, (0.0, 1.0), args.test_layouts)
            print(f"| {view} | {n_layouts} | {len(x):,} | {args.updates:,} | {greedy:.2f} | {counted:.2f} | "
                  f"{share:.2f} | {time.time() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
