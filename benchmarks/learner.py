"""Our DQN update (rrt_ray.learner.DQNLearner.update) vs a bare torch loop, same run, same machine.

The bare loop is the least a DQN update can do: the same [256, 256] relu MLP and target network,
torch.from_numpy on the batch, max_a Q_target(s') TD targets, MSE, Adam, a hard target copy every
10 updates. Ours runs with the paper's learner config (learner.* defaults). Both use the same
torch threads (the learner keeps what it is configured with). Timed in alternating rounds, so load
from other processes lands on both; we print the median ms per update and bare / ours.

    .venv/bin/python benchmarks/learner.py [--batches 1000 10000] [--updates 30] [--rounds 5] [--threads N]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np
import torch
import torch.nn.functional as F

from rrt_ray.config import Config
from rrt_ray.learner import DQNLearner, QNetwork

OBS, ACTIONS = 2, 3  # MountainCar


def batch_of(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {"obs": rng.normal(size=(n, OBS)).astype(np.float32), "action": rng.integers(ACTIONS, size=n),
            "reward": -np.ones(n, np.float32), "next_obs": rng.normal(size=(n, OBS)).astype(np.float32),
            "terminated": rng.random(n) < 0.01}


class BareDQN:
    def __init__(self, gamma: float, lr: float):
        torch.manual_seed(0)
        self.q = QNetwork(OBS, ACTIONS, [256, 256]).net
        self.target = QNetwork(OBS, ACTIONS, [256, 256]).net
        self.target.load_state_dict(self.q.state_dict())
        self.opt = torch.optim.Adam(self.q.parameters(), lr=lr)
        self.gamma, self.updates = gamma, 0

    def update(self, b: dict[str, np.ndarray]) -> None:
        obs, next_obs = torch.from_numpy(b["obs"]), torch.from_numpy(b["next_obs"])
        action, reward = torch.from_numpy(b["action"]), torch.from_numpy(b["reward"])
        done = torch.from_numpy(b["terminated"]).float()
        with torch.no_grad():
            y = reward + self.gamma * (1.0 - done) * self.target(next_obs).max(1).values
        loss = F.mse_loss(self.q(obs).gather(1, action[:, None]).squeeze(1), y)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.updates += 1
        if self.updates % 10 == 0:
            self.target.load_state_dict(self.q.state_dict())


def time_ms(update, batches: list[dict], n: int) -> float:
    t = time.perf_counter()
    for i in range(n):
        update(batches[i % len(batches)])
    return (time.perf_counter() - t) / n * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--updates", type=int, default=30, help="updates per timed round")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads for both (default: torch's)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = Config()
    print(f"# learner update, torch {torch.__version__}, {torch.get_num_threads()} torch threads, "
          f"{platform.processor() or platform.machine()}; [256, 256] relu MLP, MountainCar shapes")
    print("| batch | ours ms/update | bare torch ms/update | ours speed / bare speed |")
    print("|---|---|---|---|")
    rng = np.random.default_rng(0)
    for n in args.batches:
        batches = [batch_of(n, rng) for _ in range(4)]
        ours = DQNLearner(obs_dim=OBS, n_actions=ACTIONS, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0)
        bare = BareDQN(cfg.learner.gamma, cfg.learner.lr)
        for f in (ours.update, bare.update):  # warm-up
            time_ms(f, batches, 3)
        a, b = [], []
        for _ in range(args.rounds):
            a.append(time_ms(ours.update, batches, args.updates))
            b.append(time_ms(bare.update, batches, args.updates))
        ma, mb = statistics.median(a), statistics.median(b)
        print(f"| {n:,} | {ma:.2f} | {mb:.2f} | {mb / ma:.3f} |", flush=True)


if __name__ == "__main__":
    main()
