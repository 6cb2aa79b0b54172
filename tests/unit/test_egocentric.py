"""network.input_features egocentric: the view of a grid observation, on hand-built grids, in both networks."""

import numpy as np
import pytest
import torch

from rrt_ray.config import Config, load_config
from rrt_ray.envs.protocol import grid_spec
from rrt_ray.errors import ConfigError
from rrt_ray.learner import DQNLearner, NumpyQ, QNetwork
from rrt_ray.learner.egocentric import egocentric, view_dim

N = 4  # a 4 x 4 grid, planes wall, goal, agent; the view shows wall and goal
SPEC = grid_spec(3, N, N, agent=2, wall=0, extras=1, view=[0, 1])
RIGHT, DOWN, LEFT, UP = range(4)  # MiniGrid's directions: +x, +y, -x, -y


def observation(walls, goal, agent, direction, extra=0.0) -> np.ndarray:
    planes = np.zeros((3, N, N), np.float32)
    for cell in walls:
        planes[0][cell] = 1.0
    planes[1][goal] = 1.0
    planes[2][agent] = 1.0
    tail = np.zeros(5, np.float32)
    tail[direction], tail[4] = 1.0, extra
    return np.concatenate([planes.reshape(-1), tail])


def view_planes(obs: np.ndarray) -> np.ndarray:
    v = egocentric(obs[None], SPEC)[0]
    size = 2 * N - 1
    return v[:-1].reshape(2, size, size), v[-1]


def test_the_view_centres_on_the_agent_reads_beyond_the_grid_as_wall_and_keeps_the_extras():
    # view index [i, j]: i follows the grid's x, j its y, agent at the centre (N-1, N-1), when facing right
    walls, goal = [(2, 1)], (3, 3)
    wall, goal_plane = view_planes(observation(walls, goal, agent=(1, 1), direction=RIGHT, extra=1.0))[0]
    c = N - 1
    assert view_dim(SPEC) == 2 * (2 * N - 1) ** 2 + 1
    assert wall[c + 1, c] == 1.0  # the wall one step ahead (+x)
    assert goal_plane[c + 2, c + 2] == 1.0 and goal_plane.sum() == 1.0
    assert wall[c - 2, c] == 1.0 and wall[c, c - 2] == 1.0  # two cells left / up of (1, 1) lie beyond the grid
    assert wall[c - 1, c] == 0.0 and wall[c, c] == 0.0  # (0, 1) and the agent's own cell are inside and free
    assert goal_plane[: c - 1].sum() == 0.0  # beyond the grid is never goal
    assert view_planes(observation(walls, goal, (1, 1), RIGHT, extra=1.0))[1] == 1.0


@pytest.mark.parametrize("direction", [DOWN, LEFT, UP])
def test_what_lies_ahead_is_in_the_same_place_of_the_view_whichever_way_the_agent_faces(direction):
    """Turning the agent turns the view: the cell in front of it always sits where +x sits facing right."""
    ahead = {RIGHT: (1, 0), DOWN: (0, 1), LEFT: (-1, 0), UP: (0, -1)}
    agent = (1, 2)
    front = (agent[0] + ahead[direction][0], agent[1] + ahead[direction][1])
    faced = view_planes(observation([front], (3, 0), agent, direction))[0][0]
    reference = view_planes(observation([(2, 2)], (3, 0), agent, RIGHT))[0][0]
    c = N - 1
    assert faced[c + 1, c] == 1.0 and reference[c + 1, c] == 1.0
    inside = faced.copy()
    inside[c + 1, c] = 0.0
    assert inside[c - 1:c + 2, c - 1:c + 2].sum() == 0.0  # nothing else next to the agent inside the grid


def test_a_layout_turned_a_quarter_with_its_agent_gives_the_same_view():
    """The view does not know which way the world is turned: rotate the grid by 90 degrees (+x -> +y) and the
    agent with it (direction + 1), and the view is unchanged."""
    rng = np.random.default_rng(0)
    turn = lambda cell: (N - 1 - cell[1], cell[0])  # (dx, dy) -> (-dy, dx): right -> down
    cells = [(x, y) for x in range(N) for y in range(N)]
    for _ in range(20):
        picked = rng.permutation(len(cells))
        agent, goal, walls = cells[picked[0]], cells[picked[1]], [cells[i] for i in picked[2:7]]
        d = int(rng.integers(4))
        a = egocentric(observation(walls, goal, agent, d)[None], SPEC)
        b = egocentric(observation([turn(w) for w in walls], turn(goal), turn(agent), (d + 1) % 4)[None], SPEC)
        np.testing.assert_array_equal(a, b)


def test_torch_and_numpy_networks_agree_and_the_weights_carry_the_view():
    rng = np.random.default_rng(1)
    obs = np.stack([observation([(0, 3), (2, 2)], (3, 0), (int(x), int(y)), int(d), float(e)) for x, y, d, e in
                    zip(rng.integers(N, size=16), rng.integers(N, size=16), rng.integers(4, size=16),
                        rng.integers(2, size=16))])
    obs = obs[np.argmax(obs[:, 2 * N * N:3 * N * N], 1) != 2 * N + 2]  # the agent not on a wall
    low, high = np.zeros(obs.shape[1]), np.ones(obs.shape[1])
    torch.manual_seed(0)
    net = QNetwork(obs.shape[1], 3, [16], "relu", (low, high), ego_spec=SPEC)
    with torch.no_grad():
        want = net(torch.as_tensor(obs)).numpy()
    weights = net.get_weights()
    np.testing.assert_allclose(NumpyQ(weights)(obs), want, rtol=1e-5, atol=1e-5)
    other = QNetwork(obs.shape[1], 3, [16], "relu", (low, high), ego_spec=SPEC)
    other.set_weights(weights)
    with torch.no_grad():
        np.testing.assert_allclose(other(torch.as_tensor(obs)).numpy(), want, rtol=1e-6, atol=1e-6)
    assert net.net[0].in_features == view_dim(SPEC)


def test_a_learner_with_the_view_updates_and_its_target_copies_it():
    cfg = Config(network={"hidden": [16], "input_features": "egocentric"}, env={"id": "MiniGrid-FourRooms-v0"},
                 learner={"batch_size": 4, "target_update_every": 1})
    obs = np.stack([observation([], (3, 3), (i, 0), RIGHT) for i in range(4)])
    learner = DQNLearner(obs_dim=obs.shape[1], n_actions=3, network_cfg=cfg.network, learner_cfg=cfg.learner,
                         seed=0, grid_spec=SPEC)
    batch = {"obs": obs, "action": np.zeros(4, np.int64), "reward": np.ones(4, np.float32), "next_obs": obs,
             "terminated": np.ones(4, bool)}
    learner.update(batch)
    with torch.no_grad():
        np.testing.assert_array_equal(learner.q(torch.as_tensor(obs)).numpy(),
                                      learner.target(torch.as_tensor(obs)).numpy())
    with pytest.raises(ValueError, match="grid_spec"):
        DQNLearner(obs_dim=obs.shape[1], n_actions=3, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0)


def test_the_view_is_refused_for_an_env_without_a_grid_observation():
    with pytest.raises(ConfigError, match=r"network.input_features='egocentric': CartPole-v1 has no grid"):
        load_config("cartpole", overrides={"network.input_features": "egocentric", "run.arms": ["rrt"]})
    with pytest.raises(ValueError, match="square"):
        grid_spec(3, 4, 5, agent=2, wall=0, extras=0, view=[0, 1])
