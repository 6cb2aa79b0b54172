"""Plug-in envs: `module:EnvId` ids, the exported adapter API, and one clear line for each mistake.

Each mistake case writes a small module of its own into tmp_path and names it in env.id, as a
user would; every error must be a ConfigError of one line naming the env id and what is missing.
"""

from __future__ import annotations

import ast
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from rrt_ray.config import Config, ConfigError, build_config
from rrt_ray.envs import registry

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"

# A deterministic 1-D chain (hidden state: the position, a float64 array in `self.state`); its step
# changes the state IN PLACE, as some envs do, so a view handed to it would be written through.
CHAIN = '''
import gymnasium as gym
import numpy as np


class Chain(gym.Env):
    def __init__(self):
        self.observation_space = gym.spaces.Box(0.0, 10.0, shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.state = np.zeros(1)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.zeros(1)
        return self.state.astype(np.float32), {}

    def step(self, action):
        self.state += 1.0 if action == 1 else -1.0  # in place
        np.clip(self.state, 0.0, 10.0, out=self.state)
        done = bool(self.state[0] >= 10.0)
        return self.state.astype(np.float32), float(done), done, False, {}
'''


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """write(name, source) -> a module `name` importable from tmp_path; registrations undone afterwards."""
    monkeypatch.syspath_prepend(str(tmp_path))
    gym_before, ours_before = set(gym.registry), dict(registry._REGISTRY)
    modules = []

    def write(name: str, source: str) -> str:
        (tmp_path / f"{name}.py").write_text(textwrap.dedent(source))
        modules.append(name)
        return name

    yield write
    for key in set(gym.registry) - gym_before:
        entry = gym.registry[key].entry_point  # its module registers it on import: a later import must run it again
        modules.append(entry.split(":")[0] if isinstance(entry, str) else getattr(entry, "__module__", ""))
        del gym.registry[key]
    registry._REGISTRY.clear()
    registry._REGISTRY.update(ours_before)
    registry._CHECKED.clear()
    for name in modules:
        sys.modules.pop(name, None)


def one_line_error(env_id: str, **env) -> str:
    with pytest.raises(ConfigError) as err:
        cfg = build_config({"env": {"id": env_id, **env}})
        registry.make_env(cfg.env)
    message = str(err.value)
    assert "\n" not in message and message.startswith("env."), message
    return message


def adapter_module(name: str, *, register_gym: str = "max_episode_steps=20", adapter: str = "") -> str:
    adapter = adapter or '''
        class ChainAdapter(GymnasiumRestorable):
            id = "Chain-v0"
            state_dim = 1
            default_low, default_high = (0.0,), (10.0,)

            def observe(self, state):
                return np.asarray(state, np.float32)
    '''
    gym_line = f"gym.register(id='Chain-v0', entry_point=Chain, {register_gym})" if register_gym is not None else ""
    return CHAIN + textwrap.dedent(f'''
        from rrt_ray.envs import EnvSpec, GymnasiumRestorable, register
        {gym_line}
    ''') + textwrap.dedent(adapter) + textwrap.dedent('''
        register(EnvSpec("Chain-v0", ChainAdapter, 1, 10.0, True, deterministic=True))
    ''')


# -- the exported API ----------------------------------------------------------------------------------
def test_the_adapter_api_is_exported():
    import rrt_ray.envs as envs

    for name in ("RestorableEnv", "GymnasiumRestorable", "EnvSpec", "register"):
        assert name in envs.__all__ and hasattr(envs, name)


def _env_calls(path: Path, names=("env",)) -> set[str]:
    """Attributes read off `env` / `self.env` in a module (what it needs from a RestorableEnv)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute):
            base = node.value
            if (isinstance(base, ast.Name) and base.id in names) or (
                    isinstance(base, ast.Attribute) and base.attr in names and isinstance(base.value, ast.Name)
                    and base.value.id == "self"):
                found.add(node.attr)
    return found


def test_the_protocol_covers_what_the_tree_collectors_and_evaluator_call():
    from rrt_ray.envs import RestorableEnv

    members = {n for n in dir(RestorableEnv) if not n.startswith("_")} | set(RestorableEnv.__annotations__)
    from rrt_ray.envs.protocol import BatchedEnv  # the optional batched step (tree.rollout_batch > 1)
    members |= {n for n in dir(BatchedEnv) if not n.startswith("_")} | set(BatchedEnv.__annotations__)
    used = set()
    for rel in ("rrt_ray/explorer/explorer.py", "rrt_ray/explorer/collectors.py", "rrt_ray/evaluation/evaluate.py"):
        used |= _env_calls(ROOT / rel)
    assert {"sample_states", "observe_many", "step_from", "reset"} <= used
    assert used <= members, f"called but not in RestorableEnv: {sorted(used - members)}"
    for env_id in ("CartPole-v1", "Acrobot-v1", "MountainCar-v0"):
        assert isinstance(registry.make_env(Config(env={"id": env_id}).env), RestorableEnv)


# -- module:EnvId ------------------------------------------------------------------------------------
def test_module_colon_id_imports_the_module_then_finds_the_env(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    cfg = build_config({"env": {"id": "rooms_env:Rooms-v0"}})
    spec = registry.get_spec(cfg.env.id)
    # the hooks route reads these facts off the env class
    assert (spec.state_dim, spec.solved_threshold, spec.goal_on_termination, spec.deterministic) == (2, 0.9, True, True)
    env = registry.make_env(cfg.env)
    assert (env.n_actions, env.obs_dim, env.max_episode_steps) == (4, 2, 100)
    state, obs = env.reset(3)
    a = env.step_from(state, 0, 1)
    b = env.step_from(state, 0, 1)  # restored, not continued: the same step twice
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(env.observe(a.state), a.obs)
    assert env.observe_many(env.sample_states(5, np.random.default_rng(0))).shape == (5, 2)


def test_an_adapter_registered_by_its_module_works_by_module_id(plugin):
    plugin("chain_ok", adapter_module("chain_ok"))
    cfg = build_config({"env": {"id": "chain_ok:Chain-v0"}, "learner": {"target": "graph"}})
    env = registry.make_env(cfg.env)
    s, _ = env.reset(0)
    for _ in range(9):
        s = env.step_from(s, 0, 1).state
    res = env.step_from(s, 9, 1)
    assert (res.state.tolist(), res.reward, res.terminated) == ([10.0], 1.0, True)


def test_default_write_state_copies_so_an_in_place_env_leaves_the_forest_row_alone(plugin):
    plugin("chain_copy", adapter_module("chain_copy"))
    env = registry.make_env(build_config({"env": {"id": "chain_copy:Chain-v0"}}).env)
    forest_states = np.array([[3.0], [5.0]])
    res = env.step_from(forest_states[0], 0, 1)  # a view of the forest's row, as the explorer passes it
    assert res.state.tolist() == [4.0]
    assert forest_states.tolist() == [[3.0], [5.0]]
    env.step_from(forest_states[1], 0, 1)
    assert res.state.tolist() == [4.0]  # a state handed out is not the env's own array either


# -- each mistake: one line naming the env and what is missing -----------------------------------------
def test_module_that_cannot_be_imported():
    msg = one_line_error("no_such_module_xyz:Rooms-v0")
    assert "cannot import module 'no_such_module_xyz'" in msg and "importable in every process" in msg
    assert "PYTHONPATH" in msg


def test_module_that_raises_on_import(plugin):
    plugin("broken_env", "raise RuntimeError('boom')\n")
    msg = one_line_error("broken_env:X-v0")
    assert "importing module 'broken_env' failed (RuntimeError: boom)" in msg


def test_module_that_registers_nothing(plugin):
    plugin("empty_env", "X = 1\n")
    msg = one_line_error("empty_env:Nothing-v0")
    assert "module 'empty_env' registers no env 'Nothing-v0'" in msg and "gymnasium.register" in msg


def test_plain_id_registered_nowhere_says_how_to_name_a_plugin():
    msg = one_line_error("NotRegistered-v0")
    assert "unknown env" in msg and "'module:EnvId'" in msg


def test_rrt_ray_registration_without_a_gymnasium_one(plugin):
    plugin("chain_nogym", adapter_module("chain_nogym", register_gym=None))
    msg = one_line_error("chain_nogym:Chain-v0")
    assert "'Chain-v0' is not registered with Gymnasium" in msg and "gymnasium.register(id='Chain-v0'" in msg


def test_gymnasium_registration_without_a_time_limit_adapter_route(plugin):
    plugin("chain_nolimit", adapter_module("chain_nolimit", register_gym=""))
    msg = one_line_error("chain_nolimit:Chain-v0")
    assert "without max_episode_steps" in msg and "max_episode_steps=N" in msg


def test_gymnasium_registration_without_a_time_limit_hooks_route(plugin, monkeypatch):
    """Rooms' own class, registered without a limit: the message is the limit, not 'hooks missing'."""
    monkeypatch.syspath_prepend(str(EXAMPLES))
    plugin("rooms_nolimit", "import gymnasium as gym\nfrom rooms_env import FourRooms\n"
                            "gym.register(id='RoomsNoLimit-v0', entry_point=FourRooms)\n")
    msg = one_line_error("rooms_nolimit:RoomsNoLimit-v0")
    assert msg.startswith("env.id='rooms_nolimit:RoomsNoLimit-v0'") and "without max_episode_steps" in msg
    assert "lacks" not in msg


def test_hooks_route_names_the_missing_hooks(plugin):
    plugin("chain_nohooks", CHAIN + "gym.register(id='ChainNoHooks-v0', entry_point=Chain, max_episode_steps=20)\n")
    msg = one_line_error("chain_nohooks:ChainNoHooks-v0")
    assert "cannot restore state: its env class Chain lacks get_state, set_state, observe_state, state_bounds" in msg


def test_adapter_without_observe(plugin):
    plugin("chain_noobs", adapter_module("chain_noobs", adapter='''
        class ChainAdapter(GymnasiumRestorable):
            id = "Chain-v0"
            state_dim = 1
            default_low, default_high = (0.0,), (10.0,)
    '''))
    msg = one_line_error("chain_noobs:Chain-v0")
    assert "adapter ChainAdapter must implement observe(state)" in msg


def test_adapter_without_an_id(plugin):
    plugin("chain_noid", adapter_module("chain_noid", adapter='''
        class ChainAdapter(GymnasiumRestorable):
            state_dim = 1

            def observe(self, state):
                return np.asarray(state, np.float32)
    '''))
    msg = one_line_error("chain_noid:Chain-v0")
    assert "adapter ChainAdapter sets no `id`" in msg


def test_adapter_state_dim_disagrees_with_its_spec(plugin):
    plugin("chain_dim", adapter_module("chain_dim").replace('EnvSpec("Chain-v0", ChainAdapter, 1,',
                                                            'EnvSpec("Chain-v0", ChainAdapter, 3,'))
    msg = one_line_error("chain_dim:Chain-v0")
    assert "EnvSpec.state_dim=3 but adapter ChainAdapter.state_dim=1" in msg


def test_adapter_whose_env_has_no_state_attribute(plugin):
    source = adapter_module("chain_nostate").replace("self.state", "self.pos")
    plugin("chain_nostate", source)
    msg = one_line_error("chain_nostate:Chain-v0")
    assert "Chain has no `state` attribute" in msg and "_write_state(state) and _read_state()" in msg


def test_reward_shaping_on_an_env_without_it(plugin):
    plugin("chain_shape", adapter_module("chain_shape"))
    msg = one_line_error("chain_shape:Chain-v0", reward_shaping="public_code")
    assert "env.reward_shaping='public_code': not defined for chain_shape:Chain-v0" in msg


# -- spaces the Q-network cannot take: one line at config-check time, naming what is supported ---------------
def hooks_env(name: str, obs_space: str, action_space: str = "gym.spaces.Discrete(2)") -> str:
    """A restorable hooks-route env with the given spaces (its observations are never read: the check comes first)."""
    return textwrap.dedent(f'''
        import gymnasium as gym
        import numpy as np


        class Odd(gym.Env):
            state_bounds = ((0.0,), (1.0,))

            def __init__(self):
                self.observation_space = {obs_space}
                self.action_space = {action_space}
                self.state = np.zeros(1)

            def reset(self, *, seed=None, options=None):
                super().reset(seed=seed)
                return self.observation_space.sample(), {{}}

            def step(self, action):
                return self.observation_space.sample(), 0.0, False, False, {{}}

            def get_state(self):
                return self.state.copy()

            def set_state(self, state):
                self.state = np.array(state)

            def observe_state(self, state):
                return self.observation_space.sample()


        gym.register(id="{name}-v0", entry_point=Odd, max_episode_steps=10)
    ''')


SPACES = {
    "image-box": ("gym.spaces.Box(0, 255, shape=(8, 8, 3), dtype=np.uint8)", "gym.spaces.Discrete(2)",
                  "observation space Box(8, 8, 3) is not supported"),
    "dict": ("gym.spaces.Dict({'pos': gym.spaces.Box(0.0, 1.0, shape=(2,))})", "gym.spaces.Discrete(2)",
             "observation space Dict is not supported"),
    "tuple": ("gym.spaces.Tuple((gym.spaces.Discrete(3), gym.spaces.Discrete(2)))", "gym.spaces.Discrete(2)",
              "observation space Tuple is not supported"),
    "discrete-obs": ("gym.spaces.Discrete(5)", "gym.spaces.Discrete(2)", "observation space Discrete() is not supported"),
    "box-actions": ("gym.spaces.Box(0.0, 1.0, shape=(2,))", "gym.spaces.Box(-1.0, 1.0, shape=(1,))",
                    "action space Box(1,) is not supported"),
}


@pytest.mark.parametrize("case", list(SPACES))
def test_unsupported_spaces_are_one_line_at_config_check(case, plugin):
    obs, act, expected = SPACES[case]
    name = f"odd_{case.replace('-', '_')}"
    plugin(name, hooks_env(name.capitalize(), obs, act))
    with pytest.raises(ConfigError) as err:
        build_config({"env": {"id": f"{name}:{name.capitalize()}-v0"}})  # the config check alone
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"env.id='{name}:{name.capitalize()}-v0': "), msg
    assert expected in msg and "a flat Box observation (shape (n,)) and a Discrete action space" in msg, msg


def test_an_adapter_on_image_observations_is_refused_when_built(plugin):
    source = adapter_module("chain_img").replace("gym.spaces.Box(0.0, 10.0, shape=(1,), dtype=np.float32)",
                                                 "gym.spaces.Box(0, 255, shape=(8, 8, 3), dtype=np.uint8)")
    plugin("chain_img", source)
    msg = one_line_error("chain_img:Chain-v0")  # make_env: the run's memory check builds it before anything is written
    assert "observation space Box(8, 8, 3) is not supported" in msg and msg.startswith("env.id='chain_img:Chain-v0'")


@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.yaml")))
def test_every_example_config_validates(name, monkeypatch):
    """The shipped examples load as written (strict keys, their plug-in env importable from examples/)."""
    from rrt_ray.config import load_config

    monkeypatch.syspath_prepend(str(EXAMPLES))
    cfg = load_config(str(EXAMPLES / name))
    assert registry.get_spec(cfg.env.id).id == cfg.env.id.split(":")[-1]


def test_hooks_route_reads_the_envs_declared_inert_actions(plugin, monkeypatch):
    """An env class's own `inert_actions` reaches the tree (tree.inert_actions declared); a bad one is one line."""
    monkeypatch.syspath_prepend(str(EXAMPLES))
    plugin("rooms_noop", "import gymnasium as gym\nfrom rooms_env import FourRooms\n"
                         "class Noop(FourRooms):\n    inert_actions = (3,)\n"
                         "class Bad(FourRooms):\n    inert_actions = (4,)\n"
                         "gym.register(id='RoomsNoop-v0', entry_point=Noop, max_episode_steps=20)\n"
                         "gym.register(id='RoomsBad-v0', entry_point=Bad, max_episode_steps=20)\n")
    assert registry.make_env(build_config({"env": {"id": "rooms_noop:RoomsNoop-v0"}}).env).inert_actions == (3,)
    msg = one_line_error("rooms_noop:RoomsBad-v0")
    assert "Bad.inert_actions=(4,): must be action indices in 0..3" in msg
