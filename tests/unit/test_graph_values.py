"""Graph values on hand-built forests whose values are known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from rrt_ray.learner.graph_values import ForestGraph, auto_resolution
from rrt_ray.types import Transitions

G = 0.9


def edges(rows, obs_dim=1):
    """rows: (state, action, reward, next_state, terminated, truncated) with scalar states."""
    n = len(rows)
    col = lambda i, dt: np.array([r[i] for r in rows], dt)
    return Transitions(obs=col(0, np.float32).reshape(n, obs_dim), action=col(1, np.int64),
                       reward=col(2, np.float32), next_obs=col(3, np.float32).reshape(n, obs_dim),
                       terminated=col(4, bool), truncated=col(5, bool), weights_version=np.zeros(n, np.int32),
                       node=np.arange(1, n + 1), parent=np.zeros(n, np.int64))


def value(graph, backup, state):
    return float(backup.v[graph.vertex_of(np.array([[state]], np.float32))[0]])


def test_a_chain_to_a_goal_gets_its_discounted_return_and_pessimistic_leaves():
    # 0 -> 1 -> 2 -> goal (terminated, reward 0; -1 per step before), plus a dead-end branch 0 -a1-> 5
    g = ForestGraph(edges([(0, 0, -1, 1, 0, 0), (1, 0, -1, 2, 0, 0), (2, 0, 0, 3, 1, 0), (0, 1, -1, 5, 0, 0)]),
                    n_actions=2, gamma=G, resolution=0)
    low = -1 / (1 - G)
    b = g.backup(fill=low)
    assert b.converged
    assert value(g, b, 2) == pytest.approx(0.0)  # terminated edge: no bootstrap
    assert value(g, b, 1) == pytest.approx(-1.0)
    assert value(g, b, 0) == pytest.approx(-1 - G)
    assert value(g, b, 5) == pytest.approx(low)  # an unexpanded leaf keeps the pessimistic fill
    q0 = b.q[g.vertex_of(np.array([[0.0]], np.float32))[0]]
    assert q0[1] == pytest.approx(-1 + G * low)  # the branch into the leaf
    np.testing.assert_allclose(g.edge_targets(b.v), [-1 - G, -1, 0, -1 + G * low])


def test_truncation_bootstraps_termination_does_not():
    g = ForestGraph(edges([(0, 0, 1, 1, 0, 1), (0, 1, 1, 2, 1, 0)]), n_actions=2, gamma=G, resolution=0)
    fill = np.array([[0.0, 0.0], [5.0, 5.0], [7.0, 7.0]])  # vertex order: sorted states 0, 1, 2
    b = g.backup(fill=fill)
    np.testing.assert_allclose(g.edge_targets(b.v), [1 + G * 5.0, 1.0])


def test_merged_branches_share_values_across_the_tree():
    # two branches reach state 4 by different paths; only the second continues from it to the goal
    rows = [(0, 0, -1, 1, 0, 0), (1, 0, -1, 4, 0, 0),  # branch A reaches 4 (a leaf in the tree)
            (0, 1, -1, 2, 0, 0), (2, 0, -1, 4, 0, 0), (4, 1, 0, 9, 1, 0)]  # branch B reaches 4 and goes on
    g = ForestGraph(edges(rows), n_actions=2, gamma=G, resolution=0)
    b = g.backup(fill=-1 / (1 - G))
    assert g.n_vertices == 5  # 0, 1, 2, 4, 9
    # branch A's end state is branch B's state 4: the goal value crosses over (a tree return would not)
    assert value(g, b, 1) == pytest.approx(-1 + G * 0.0)
    assert value(g, b, 0) == pytest.approx(-1 + G * (-1))


def test_cycles_converge_to_the_exit_value():
    # 0 <-> 1 loop with -1 per step, exit from 1 to a goal worth +10 (terminated)
    rows = [(0, 0, -1, 1, 0, 0), (1, 0, -1, 0, 0, 0), (1, 1, 10, 2, 1, 0), (0, 1, -1, 0, 0, 0)]
    g = ForestGraph(edges(rows), n_actions=2, gamma=G, resolution=0)
    b = g.backup(fill=-1 / (1 - G))
    assert b.converged
    assert value(g, b, 1) == pytest.approx(10.0)
    assert value(g, b, 0) == pytest.approx(-1 + G * 10.0)


def test_a_loop_with_no_exit_settles_at_its_own_return():
    g = ForestGraph(edges([(0, 0, -1, 0, 0, 0), (0, 1, -1, 0, 0, 0)]), n_actions=2, gamma=G, resolution=0)
    b = g.backup(fill=-1 / (1 - G), tol=1e-9)
    assert value(g, b, 0) == pytest.approx(-1 / (1 - G), rel=1e-6)


def test_grid_merging_joins_states_within_a_cell_and_averages_their_edges():
    rows = [(0.01, 0, 1.0, 0.51, 1, 0), (0.02, 0, 3.0, 0.52, 1, 0), (0.03, 1, 0.0, 0.53, 1, 0)]
    g = ForestGraph(edges(rows), n_actions=2, gamma=G, resolution=0.1, low=np.zeros(1), span=np.ones(1))
    assert g.n_vertices == 2  # [0, 0.1) and [0.5, 0.6)
    b = g.backup(fill=0.0)
    u = g.vertex_of(np.array([[0.015]], np.float32))[0]
    np.testing.assert_allclose(b.q[u], [2.0, 0.0])  # the two action-0 edges averaged
    assert g.vertex_of(np.array([[0.95]], np.float32))[0] == -1  # no vertex there


def test_auto_resolution_is_exact_for_grids_and_half_a_step_for_continuous_moves():
    grid = np.array([[0, 0], [0, 1], [1, 1]], np.float64)
    assert auto_resolution(grid[:-1], grid[1:], np.zeros(2), np.ones(2)) == 0.0
    x = np.linspace(0, 1, 51)[:, None]
    assert auto_resolution(x[:-1], x[1:], np.zeros(1), np.ones(1)) == pytest.approx(0.01)


def test_goal_edges_are_the_greedy_edges_of_vertices_whose_chain_terminates():
    rows = [(0, 0, -1, 1, 0, 0), (1, 0, 0, 2, 1, 0), (0, 1, -1, 3, 0, 0), (3, 0, -1, 4, 0, 0)]
    g = ForestGraph(edges(rows), n_actions=2, gamma=G, resolution=0)
    b = g.backup(fill=-1 / (1 - G))
    assert g.goal_edges(b.q, max_len=10).tolist() == [0, 1]  # 0 -> 1 -> goal; 3 -> 4 never terminates
    assert g.goal_edges(b.q, max_len=0).tolist() == [1]  # only the edge that terminates itself


def test_margin_loss_is_zero_once_the_expert_action_leads_by_the_margin():
    import torch

    from rrt_ray.learner.dqn import margin_loss

    q = torch.tensor([[1.0, 0.0, 0.5], [0.0, 0.3, 0.0]])
    expert = torch.tensor([0, 1])
    # row 0: max(1, 0 + .8, .5 + .8) - 1 = 0.3; row 1: max(0 + .8, .3, 0 + .8) - .3 = 0.5
    assert float(margin_loss(q, expert, 0.8)) == pytest.approx((0.3 + 0.5) / 2)
    assert float(margin_loss(torch.tensor([[2.0, 0.0]]), torch.tensor([0]), 0.8)) == 0.0
    # two expert actions tie (two equally short routes): neither is pushed below the other, only the third down
    q3 = torch.tensor([[1.0, 0.9, 0.5]])
    both = torch.tensor([[True, True, False]])
    assert float(margin_loss(q3, torch.tensor([1]), 0.8, both)) == pytest.approx(max(1.0, 0.9, 0.5 + 0.8) - 1.0)
    assert float(margin_loss(q3, torch.tensor([1]), 0.8)) == pytest.approx(1.0 + 0.8 - 0.9)  # one label: 0 pushed
    assert float(margin_loss(torch.tensor([[1.0, 0.9, 0.1]]), torch.tensor([1]), 0.8, both)) == 0.0


def test_the_expert_actions_are_every_tried_action_that_ties_the_best():
    """A vertex with two equally short routes to the goal has both as expert actions; an untried action that the
    fill rates as high is none."""
    from types import SimpleNamespace

    from rrt_ray.config import LearnerConfig
    from rrt_ray.learner.graph_values import GraphTargets

    # 0 -a0-> 1 -a0-> goal and 0 -a1-> 2 -a0-> goal: from 0 both a0 and a1 take two steps; a2 is never tried
    rows = [(0, 0, 0, 1, 0, 0), (0, 1, 0, 2, 0, 0), (1, 0, 1, 3, 1, 0), (2, 0, 1, 3, 1, 0)]
    learner = SimpleNamespace(cfg=LearnerConfig(gamma=G, tree_leaf="lower_bound"), n_actions=3)
    targets = GraphTargets(edges(rows), learner, low=0.0, max_path=10)
    targets.refresh()
    rng = np.random.default_rng(0)
    batches = [targets.expert_batch(64, rng) for _ in range(20)]  # each draws min(64, 3 goal-path edges)
    obs = np.concatenate([b["expert_obs"][:, 0] for b in batches])
    mask = np.concatenate([b["expert_mask"] for b in batches])
    assert (obs == 0).any() and (mask[obs == 0] == [True, True, False]).all()
    assert (mask[obs != 0] == [True, False, False]).all()


def test_the_forest_policy_acts_by_graph_values_where_it_has_the_state_and_by_the_network_elsewhere():
    from rrt_ray.learner.forest_policy import ForestQ

    g = ForestGraph(edges([(0, 0, -1, 1, 0, 0), (1, 1, 0, 2, 1, 0), (0, 1, -1, 0, 0, 0)]), n_actions=2,
                    gamma=G, resolution=0)
    b = g.backup(fill=-1 / (1 - G))
    net = lambda obs: np.tile([[5.0, -5.0]], (len(obs), 1))
    policy = ForestQ(g, b.q, net)
    q = policy(np.array([[0.0], [1.0], [7.0]], np.float32))
    assert q.argmax(axis=1).tolist() == [0, 1, 0]  # 0 -> 1 -> goal from the graph; 7 is unknown: the network
    np.testing.assert_allclose(q[2], [5.0, -5.0])
    assert (policy.hits, policy.queries) == (2, 3)


def test_the_forest_policy_leaves_vertices_that_know_no_path_above_the_floor_to_the_network():
    from rrt_ray.learner.forest_policy import ForestQ

    low = -1 / (1 - G)
    g = ForestGraph(edges([(0, 0, -1, 1, 0, 0), (1, 1, 0, 2, 1, 0), (5, 0, -1, 6, 0, 0)]), n_actions=2,
                    gamma=G, resolution=0)
    b = g.backup(fill=low)
    net = lambda obs: np.tile([[0.0, 1.0]], (len(obs), 1))
    policy = ForestQ(g, b.q, net, floor=low)
    # 0 knows a path (action 0); 5 -> 6 leads nowhere better than the floor: the network's action 1
    assert policy(np.array([[0.0], [5.0]], np.float32)).argmax(axis=1).tolist() == [0, 1]


def test_the_forest_policy_acts_on_the_targets_graph_and_borrows_the_nearest_vertex_within_its_radius():
    from types import SimpleNamespace

    from rrt_ray.config import LearnerConfig
    from rrt_ray.learner.forest_policy import ForestQ
    from rrt_ray.learner.graph_values import GraphTargets

    # 0.01 -a0-> 0.02 -a0-> goal; 0.31 -a1-> 0.32 (a dead end); the pool spans [0.01, 0.91]
    rows = [(0.01, 0, -1, 0.02, 0, 0), (0.02, 0, 0, 0.91, 1, 0), (0.31, 1, -1, 0.32, 0, 0)]
    low = -1 / (1 - G)
    learner = SimpleNamespace(cfg=LearnerConfig(gamma=G, graph_resolution=0.0, tree_leaf="lower_bound"), n_actions=2)
    targets = GraphTargets(edges(rows), learner, low=low, max_path=0)
    graph, q = targets.forest_values()
    assert graph is targets.graph and graph.n_vertices == 5  # exact vertices: one graph for targets and policy
    np.testing.assert_array_equal(q, targets.pessimistic().q)
    net = lambda obs: np.tile([[0.0, 1.0]], (len(obs), 1))
    policy = ForestQ(graph, q, net, radius=0.02, floor=low)
    # 0.025 is no vertex: 0.02 lies 0.0056 away in normalised units (inside 0.02) and knows the goal by action 0;
    # 0.6 has no vertex near: the network's action 1
    out = policy(np.array([[0.025], [0.6]], np.float32))
    assert out.argmax(axis=1).tolist() == [0, 1]
    np.testing.assert_allclose(out[0], q[graph.vertex_of(np.array([[0.02]], np.float32))[0]])
    assert ForestQ(graph, q, net, radius=0.0, floor=low)(np.array([[0.025]], np.float32)).argmax() == 1  # exact only


class _OffLattice:
    """A start at 0.1 that borrows vertex 0.0's values, where action 1 reaches the goal. From 0.1 action 1 does
    nothing (a wall the vertex does not have); action 0 steps onto the vertex. -1 per step, 20 steps."""

    n_actions, max_episode_steps = 2, 20

    def reset(self, seed):
        return np.array([0.1]), np.array([0.1], np.float32)

    def step_from(self, state, elapsed, action):
        from rrt_ray.envs.protocol import StepResult

        x = float(state[0])
        nxt = x if (x == 0.1 and action == 1) else (0.0 if action == 0 else 1.0)
        return StepResult(np.array([nxt]), np.array([nxt], np.float32), -1.0, nxt == 1.0, elapsed + 1 >= 20)


def test_an_episode_memory_leaves_a_borrowed_action_that_does_nothing_and_a_stateless_policy_repeats_it():
    from rrt_ray.evaluation.evaluate import greedy_episodes
    from rrt_ray.learner.forest_policy import ForestQ

    g = ForestGraph(edges([(0.0, 1, -1, 1.0, 1, 0), (0.0, 0, -1, 0.0, 0, 0)]), n_actions=2, gamma=G, resolution=0)
    q_table = np.zeros((g.n_vertices, 2), np.float32)
    q_table[g.vertex_of(np.array([[0.0]], np.float32))[0]] = [-3.0, -1.0]  # the vertex: action 1 is best
    stateless = ForestQ(g, q_table, network=None, radius=0.5)
    returns, _, ended = greedy_episodes(_OffLattice(), stateless, [0])
    assert returns.tolist() == [-20.0] and not ended[0]  # action 1 from 0.1 until the time limit
    remembering = ForestQ(g, q_table, network=None, radius=0.5, memory=True)
    # LRTA*: h(0.1) = -1, then -1 + 0.9 h: -1.9, -2.71, -3.439 < -3, so the 4th step takes action 0, the 5th the goal
    returns, steps, ended = greedy_episodes(_OffLattice(), remembering, [0, 1])
    assert returns.tolist() == [-5.0, -5.0] and ended.all() and steps == 10  # each episode has its own memory
    again = ForestQ.from_arrays(remembering.arrays(), network=None)
    assert greedy_episodes(_OffLattice(), again, [0])[0].tolist() == [-5.0]  # the policy file keeps the memory


def test_a_repeat_cost_leaves_a_margin_ranked_action_that_does_nothing_where_lrta_alone_keeps_it():
    """Where the values rank actions by a margin (99 here) rather than by what they are worth, LRTA*'s discount
    never brings the useless action below the other; charging the margin per repeat leaves it at once."""
    from rrt_ray.evaluation.evaluate import greedy_episodes
    from rrt_ray.learner.forest_policy import ForestQ

    g = ForestGraph(edges([(0.0, 1, -1, 1.0, 1, 0), (0.0, 0, -1, 0.0, 0, 0)]), n_actions=2, gamma=G, resolution=0)
    q_table = np.zeros((g.n_vertices, 2), np.float32)
    q_table[g.vertex_of(np.array([[0.0]], np.float32))[0]] = [-100.0, -1.0]
    lrta = ForestQ(g, q_table, network=None, radius=0.5, memory=True)
    assert greedy_episodes(_OffLattice(), lrta, [0])[0].tolist() == [-20.0]  # h -> -10, never below -100
    charged = ForestQ(g, q_table, network=None, radius=0.5, memory=True, repeat_cost=99.0)
    # 0.1 -a1-> 0.1 (nothing), then a1 costs -1.9 - 99 < -100: a0 onto the vertex, a1 into the goal
    returns, _, ended = greedy_episodes(_OffLattice(), charged, [0, 1])
    assert returns.tolist() == [-3.0, -3.0] and ended.all()
    again = ForestQ.from_arrays(charged.arrays(), network=None)
    assert again.repeat_cost == 99.0 and greedy_episodes(_OffLattice(), again, [0])[0].tolist() == [-3.0]
    older = {**charged.arrays(), "forest.scalars": charged.arrays()["forest.scalars"][:4]}  # a file from before
    assert ForestQ.from_arrays(older, network=None).repeat_cost == 0.0


def test_no_goal_paths_where_termination_is_failure():
    """max_path 0 (CartPole: the episode terminates when the pole falls): a vertex whose greedy edge terminates is
    no goal path, so the margin loss gets none; with a time limit (termination = success) it is one."""
    from types import SimpleNamespace

    from rrt_ray.config import LearnerConfig
    from rrt_ray.learner.graph_values import GraphTargets

    rows = [(0, 0, 1, 1, 0, 0), (1, 0, 1, 2, 1, 0), (1, 1, 1, 3, 1, 0)]  # from 1 every tried action terminates
    learner = SimpleNamespace(cfg=LearnerConfig(gamma=G, tree_leaf="lower_bound"), n_actions=2)
    failure = GraphTargets(edges(rows), learner, low=0.0, max_path=0)
    failure.refresh()
    assert len(failure.expert) == 0
    goal = GraphTargets(edges(rows), learner, low=0.0, max_path=10)
    goal.refresh()
    assert len(goal.expert) == 2  # 0 -> 1, and 1's greedy terminating edge


def test_growing_targets_rebuild_by_a_quarter_and_leave_the_newest_transitions_to_td():
    """Online mode: graph values over the buffer so far, rebuilt once it grew by `growth`; the slots collected
    after the last build get -inf (td_graph_bound's max then keeps TD); a final build covers everything."""
    from types import SimpleNamespace

    from rrt_ray.config import LearnerConfig
    from rrt_ray.learner.graph_values import GraphTargets, GrowingGraphTargets

    chain = [(float(i), 0, -1, float(i + 1), i == 9, 0) for i in range(10)]  # 0 -> 1 -> ... -> 10, the last terminates
    learner = SimpleNamespace(cfg=LearnerConfig(gamma=G, tree_leaf="lower_bound"), n_actions=2)
    growing = GrowingGraphTargets(learner, low=-1 / (1 - G), max_path=0, growth=0.25)
    assert growing.due(4) and not growing.due(0)
    growing.rebuild(edges(chain[:4]))
    assert not growing.due(4, final=True)  # nothing new since the build
    assert growing.due(5) and growing.due(4 + 1, final=True)  # 5 >= 4 * 1.25
    growing.growth = 0.5
    assert not growing.due(5) and growing.due(5, final=True) and growing.due(6)
    growing.growth = 0.25
    t = growing.at(np.array([0, 3, 4, 9]), update=0)
    assert np.isneginf(t[2:]).all()  # collected after the build
    alone = GraphTargets(edges(chain[:4]), learner, low=-1 / (1 - G), max_path=0)
    np.testing.assert_allclose(t[:2], alone.at(np.array([0, 3]), update=0))
    growing.rebuild(edges(chain))
    assert growing.builds == 2 and growing.stats()["graph/covered"] == 10
    full = growing.at(np.arange(10), update=0)
    np.testing.assert_allclose(full[::-1][:3], [-1, -1 - G, -1 - G - G * G], rtol=1e-5)  # back from the goal


def test_a_loaded_forest_policy_carries_its_episode_memory_through_reset_and_observe():
    """`load_policy`'s object in a user's own loop acts as the evaluator scored it: reset, then observe each step."""
    from rrt_ray.evaluation.policy import Policy
    from rrt_ray.learner.forest_policy import ForestQ

    g = ForestGraph(edges([(0.0, 1, -1, 1.0, 1, 0), (0.0, 0, -1, 0.0, 0, 0)]), n_actions=2, gamma=G, resolution=0)
    q_table = np.zeros((g.n_vertices, 2), np.float32)
    q_table[g.vertex_of(np.array([[0.0]], np.float32))[0]] = [-3.0, -1.0]
    policy = Policy(header={}, arrays={}, q=ForestQ(g, q_table, network=None, radius=0.5, memory=True))
    env = _OffLattice()

    def episode(policy, remember: bool) -> float:
        state, obs = env.reset(0)
        total = 0.0
        if remember:
            policy.reset()
        for t in range(env.max_episode_steps):
            step = env.step_from(state, t, policy(obs))
            if remember:
                policy.observe(step.reward, step.obs, step.terminated)
            state, obs, total = step.state, step.obs, total + step.reward
            if step.terminated or step.truncated:
                break
        return total

    assert episode(policy, remember=True) == -5.0  # as greedy_episodes scored it
    # never reset: the policy alone, stateless
    assert episode(Policy(header={}, arrays={}, q=policy.q), remember=False) == -20.0
