"""The one evaluator: greedy play, its seeds apart from every training reset, standard rewards and Gymnasium's
own time limit whatever the training env's shaping or step cap. Checked against plain `gym.make` rollouts."""

import gymnasium as gym
import numpy as np
import pytest

from rrt_ray.config import Config
from rrt_ray.distributed.collect import worker_factory
from rrt_ray.envs import make_env
from rrt_ray.envs.protocol import GymnasiumRestorable
from rrt_ray.evaluation.evaluate import Evaluator
from rrt_ray.learner import NumpyQ
from tests.conftest import random_weights


def gym_greedy_return(env_id: str, q: NumpyQ, seed: int, **make) -> tuple[float, int]:
    """One greedy episode in a fresh Gymnasium env: argmax of Q on each observation, rewards as Gymnasium pays."""
    env = gym.make(env_id, **make)
    obs, _ = env.reset(seed=seed)
    total, steps, done = 0.0, 0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(int(q(np.asarray(obs, np.float32)[None])[0].argmax()))
        total += float(reward)
        steps += 1
        done = terminated or truncated
    return total, steps


# the evaluator steps all live episodes at once with each env's batched dynamics: equal to Gymnasium's own step
@pytest.mark.parametrize("env_id", ["CartPole-v1", "MountainCar-v0", "Acrobot-v1", "SparsePointMaze-v0", "SparseKeyDoor-v0"])
def test_greedy_returns_match_gymnasium_on_the_test_seeds(env_id):
    cfg = Config(env={"id": env_id}, eval={"episodes": 4, "seed_base": 1_000_000, "validation_episodes": 2,
                                           "validation_seed_base": 2_000_000})
    env = make_env(cfg.env)
    weights = random_weights(env.obs_dim, env.n_actions, hidden=(16,), seed=3)
    q = NumpyQ(weights)
    ev = Evaluator(env_cfg=cfg.env, eval_cfg=cfg.eval)
    out = ev(weights)
    test = [gym_greedy_return(env_id, q, 1_000_000 + i) for i in range(4)]
    val = [gym_greedy_return(env_id, q, 2_000_000 + i) for i in range(2)]
    assert out["eval/return_mean"] == pytest.approx(np.mean([r for r, _ in test]))
    assert out["eval/return_std"] == pytest.approx(np.std([r for r, _ in test]))
    assert out["eval/return_min"] == min(r for r, _ in test) and out["eval/episodes"] == 4
    assert out["eval/val_return_mean"] == pytest.approx(np.mean([r for r, _ in val]))
    paper = gym_greedy_return(env_id, q, cfg.eval.paper_style_seed)
    assert out["eval/paper_style_return"] == pytest.approx(paper[0])
    assert ev.env_steps == sum(s for _, s in test + val) + paper[1]  # counted apart from training steps


def test_shaping_and_a_step_cap_change_only_the_paper_style_figure():
    """Training with shaped rewards and a 20-step cap: the scored episodes still use standard rewards and
    Gymnasium's 200-step limit; only paper_style follows the training env."""
    env_id = "MountainCar-v0"
    plain = Config(env={"id": env_id}, eval={"episodes": 3, "validation_episodes": 0})
    shaped = Config(env={"id": env_id, "reward_shaping": "public_code", "max_episode_steps": 20},
                    eval={"episodes": 3, "validation_episodes": 0})
    weights = random_weights(2, 3, hidden=(16,), seed=1)
    q = NumpyQ(weights)
    a, b = Evaluator(env_cfg=plain.env, eval_cfg=plain.eval)(weights), Evaluator(env_cfg=shaped.env,
                                                                                  eval_cfg=shaped.eval)(weights)
    want = [gym_greedy_return(env_id, q, 1_000_000 + i) for i in range(3)]
    for out in (a, b):
        assert out["eval/return_mean"] == pytest.approx(np.mean([r for r, _ in want]))
    assert all(steps > 20 for _, steps in want)  # the scored episodes ran past the training cap
    capped, steps = gym_greedy_return(env_id, q, plain.eval.paper_style_seed, max_episode_steps=20)
    assert steps <= 20 and b["eval/paper_style_return"] != pytest.approx(capped)  # shaped: not the plain -20
    assert a["eval/paper_style_return"] == pytest.approx(gym_greedy_return(env_id, q, plain.eval.paper_style_seed)[0])


@pytest.mark.parametrize("kind", ["random", "epsilon_greedy", "rrt"])
def test_training_resets_never_draw_an_evaluation_seed(kind, monkeypatch):
    """Every reset a collector makes draws a seed below eval.seed_base; test and validation seeds lie above."""
    cfg = Config(env={"id": "CartPole-v1"}, tree={"n_roots": 30, "n_samples": 300},
                 eval={"seed_base": 40, "episodes": 5, "validation_seed_base": 45, "validation_episodes": 5})
    weights = random_weights(4, 2, hidden=(16,))
    seen: list[int] = []
    reset = GymnasiumRestorable.reset

    def recording_reset(self, seed):
        seen.append(int(seed))
        return reset(self, seed)

    with monkeypatch.context() as m:  # from construction on (the explorer resets its roots when built)
        m.setattr(GymnasiumRestorable, "reset", recording_reset)
        worker_factory(kind, cfg, np.random.SeedSequence(0), weights=weights)().grow(300)
    ev = Evaluator(env_cfg=cfg.env, eval_cfg=cfg.eval)
    assert len(seen) >= 10  # enough draws from [0, 40) that a wrong bound would show
    assert max(seen) < cfg.eval.seed_base
    assert not set(seen) & set(ev.seeds + ev.val_seeds)
    assert min(ev.seeds) == 40 and min(ev.val_seeds) == 45
