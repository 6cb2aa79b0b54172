"""Typed, strict run configuration.

Every section is a pydantic model that rejects unknown keys and casts values to their
declared type (so `--set learner.lr=3e-4` and YAML's `1e-5`-as-string both become floats).
Validation never rewrites a value: what is saved beside a result is what ran.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Literal, Optional

import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from rrt_ray.errors import ConfigError  # re-exported: `from rrt_ray.config import ConfigError` keeps working

Arm = Literal["rrt", "fixed_buffer", "dqn", "rllib_dqn", "rllib_rrt", "sb3_dqn"]
SB3Key = Literal["learning_rate", "batch_size", "buffer_size", "learning_starts", "gamma", "target_update_interval",
                 "train_freq", "gradient_steps", "exploration_fraction", "exploration_initial_eps",
                 "exploration_final_eps", "tau", "max_grad_norm"]
"""the DQN(...) settings of the sb3_dqn arm that baselines.sb3_overrides may replace"""


class _Section(BaseModel):
    # allow_inf_nan=False: every float field must be finite (`inf`/`nan` would run and report NaN losses);
    # use_attribute_docstrings: the string under each field becomes its description (`rrt-ray explain`)
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False,
                              use_attribute_docstrings=True)


class RunConfig(_Section):
    """name, root seed, arms, mode and one env-step budget of the run"""

    name: str = "run"
    """name of the run; results go to `<out_dir>/<name>`"""
    seed: int = Field(default=0, ge=0)
    """root seed (>= 0); every actor, pool and learner seed is spawned from it"""
    on_grid_observation: dict[str, dict[str, Any]] = Field(default_factory=dict)
    """sections' keys that replace the config's own where the env's observation is a grid
    (EnvSpec.grid_observation: the MiniGrid ids), e.g. {network: {input_features: egocentric}}; a --set of the
    same key still wins. best/default holds its grid rule here; --print-config shows the keys applied, and the
    resolved config holds them in their sections with this emptied (a resume cannot apply it twice)"""
    out_dir: str = "results"
    """folder that receives one sub-folder per run"""
    arms: list[Arm] = Field(default_factory=lambda: ["rrt", "fixed_buffer", "dqn"], min_length=1)
    """which arms to run: rrt (the tree), fixed_buffer (random-policy pool), dqn (online epsilon-greedy); peers:
    rllib_dqn, rllib_rrt (RLlib), sb3_dqn (Stable-Baselines3 with RL Zoo's settings, extra `sb3`)"""
    mode: Literal["paper", "online"] = "paper"
    """rrt arm: `paper` = frozen guide, fixed forest, fresh learner; `online` = the learner guides the forest as it learns"""
    progress: Optional[bool] = None
    """progress bars; None = only on an interactive terminal outside CI"""
    env_steps: Optional[int] = Field(default=None, ge=1)
    """one env-step budget for every arm, every phase counted: sets tree.n_samples (after guide.pool_size),
    baselines.dqn_env_steps and fixed_buffer_size, and derives learner.updates and eval_every from it, and
    tree.n_roots where each reset seed draws its own layout (see BUDGET_RULE), wherever the config does not set
    them itself; None = each size as given"""

    @field_validator("arms")
    @classmethod
    def _distinct_arms(cls, arms):
        twice = sorted({a for a in arms if arms.count(a) > 1})
        if twice:
            raise ValueError(f"run.arms={arms!r}: each arm at most once ({', '.join(twice)} given twice)")
        return arms


class EnvConfig(_Section):
    """which env, its training time limit and reward, and the hidden-state bounds for random targets"""

    id: str = "CartPole-v1"
    """Gymnasium id of a restorable env (see rrt_ray.envs.registry); a plug-in env as `module:EnvId`, whose module
    is imported first in every process (it must be importable there: installed, or on PYTHONPATH)"""
    max_episode_steps: Optional[int] = Field(default=None, ge=1)
    """time limit for training; None = Gymnasium's own (CartPole 500, Acrobot 500, MountainCar 200)"""
    reward_shaping: Literal["none", "public_code"] = "none"
    """training reward; `public_code` = the paper's code shaping (not potential-based). Evaluation always uses standard rewards"""
    state_low: Optional[list[float]] = None
    """lower bounds of the hidden state for random targets; None = the adapter's (the public code's) bounds"""
    state_high: Optional[list[float]] = None
    """upper bounds of the hidden state for random targets"""


class NetworkConfig(_Section):
    """the Q-network MLP every arm of ours uses, and its input scaling and features"""

    hidden: list[int] = Field(default_factory=lambda: [256, 256], min_length=1)
    """hidden layer sizes of the Q-network MLP (paper: [256, 256])"""
    activation: Literal["relu", "tanh"] = "relu"
    """activation after each hidden layer"""
    input_norm: Literal["none", "obs_bounds"] = "none"
    """obs_bounds: scale each observation dimension the env's observation space bounds onto [-1, 1] inside the
    network (unbounded dimensions pass unscaled); none = raw observations (the paper)"""
    input_features: Literal["none", "fourier", "egocentric"] = "none"
    """fourier: fixed random Fourier features [sin(Bx), cos(Bx)] of the (scaled) input before the MLP, for
    low-dimensional states with sharp structure (walls, doorways); egocentric: a grid observation's planes
    re-centred on the agent and turned to face one way, unscaled (MiniGrid; acting in unseen layouts,
    docs/learning.md item 12); our arms only (not the RLlib arms)"""
    fourier_features: int = Field(default=256, ge=1)
    """rows of B for input_features fourier (the MLP then sees twice as many inputs)"""
    fourier_scale: float = Field(default=10.0, gt=0)
    """standard deviation of B's entries: higher resolves finer structure (and generalises less)"""

    @model_validator(mode="after")
    def _positive(self):
        if any(h < 1 for h in self.hidden):
            raise ValueError(f"network.hidden={self.hidden!r}: every layer size must be >= 1")
        return self


class LearnerConfig(_Section):
    """the DQN learner every arm of ours shares: optimiser, loss, value targets, evaluation cadence"""

    lr: float = Field(default=1e-3, gt=0)
    """Adam learning rate"""
    lr_final: float = Field(default=1.0, gt=0, le=1)
    """the learning rate at the last update, as a fraction of lr, reached linearly over the learner's updates
    (learner.updates; the guide's guide.updates); 1 = constant"""
    gamma: float = Field(default=0.999, ge=0, le=1)
    """discount factor (paper: 0.999)"""
    batch_size: int = Field(default=1000, ge=1)
    """minibatch size, sampled uniformly with replacement from the buffer"""
    updates: int = Field(default=1000, ge=1)
    """gradient updates per arm (the same for every arm)"""
    restarts: int = Field(default=1, ge=1)
    """rrt arm: fresh learners trained on the same forest, each from its own initialisation and minibatch stream (the
    first is the run's usual one, so its rows are those of restarts 1) and evaluated like it; the validation seeds
    pick the snapshot among all of them (phases fresh, fresh.2, forest.2, ...). On one MountainCar forest (50k)
    four draws of the network's training randomness selected test means from -99.0 to -119.5 (docs/learning.md
    item 18). Each restart costs one more learner.updates; best/default: 2 (its grid rule: 1)"""
    parallel_restarts: bool = True
    """learner.restarts' learners 2..R train on Ray tasks of one CPU each while the run's process trains the
    first, where there are CPUs for them (2 or more, or a Ray already up); their rows are those they would have
    one after another (each its own seeds, one torch thread). false: one after another in the run's process"""
    target_update_every: int = Field(default=10, ge=1)
    """copy the online network into the target network every T updates"""
    loss: Literal["mse", "huber"] = "mse"
    """TD loss: mse (the paper) or huber (smooth L1)"""
    double_q: bool = False
    """double DQN: the online network picks the next action, the target network values it"""
    grad_clip: Optional[float] = Field(default=None, gt=0)
    """clip the gradient's global norm to this; None = no clipping"""
    target: Literal["td", "graph", "td_graph_bound"] = "td"
    """value target on fixed pools (rrt, fixed_buffer arms; the dqn arm's circular buffer stays td):
    td (the paper); graph = r + gamma V(s') with V from value iteration over the forest merged into a graph
    (states in one graph_resolution cell are one vertex, so branches share values; untried actions filled per
    tree_leaf); td_graph_bound = max(td, graph). Tree returns (the best return below each edge) measured no
    better than td and were removed (docs/reproduction.md)"""
    graph_resolution: Optional[float] = Field(default=0.0, ge=0)
    """graph targets: side of the merge cell in observation units normalised to the pool's range; 0 = only
    coinciding states merge (the values are then exact for a deterministic env); None = half the median step
    length, or 0 for grid-valued observations (Acrobot, best/default, validation seeds 0-1: -91.7 / -81.8 with
    0 against -100.0 / -125.1 with None)"""
    margin_weight: float = Field(default=0.0, ge=0)
    """weight of a large-margin loss (DQfD) on the forest's goal paths: max_a [Q(s,a) + margin*(a != a_E)] -
    Q(s, a_E) for the graph-greedy action a_E of every state whose greedy chain reaches termination (goal envs;
    needs a graph target); 0 = off. With learner.target graph and network.input_features egocentric it is what
    acts in unseen FourRooms layouts (docs/learning.md item 14)"""
    margin_ties: bool = False
    """the margin loss takes every action the graph values equally best as a_E (a grid's equally short routes are
    then not pushed apart); False = the one greedy action (the first of a tie); best/default's grid rule sets True"""
    margin: float = Field(default=0.8, gt=0)
    """the margin of margin_weight's loss (DQfD: 0.8); the forest policy's episode memory also charges it per
    repeat of an (observation, action) (eval.forest_memory)"""
    tree_leaf: Literal["target_q", "lower_bound"] = "target_q"
    """graph targets at untried actions and unexpanded leaves: Q_target (recomputed as the target net copies), or
    the lowest return the rewards allow (computed once; every value is then a real, achievable lower bound)"""
    clip_targets: bool = False
    """clip TD targets to the return bounds the rewards allow (standard rewards only)"""
    eval_every: int = Field(default=100, ge=1)
    """evaluate the greedy policy every this many updates"""
    on_divergence: Literal["stop", "warn"] = "stop"
    """a non-finite TD loss, Q value or weight, or |Q| above divergence_limit: stop the arm (and the run, exit 1),
    or warn once and go on; either way the summary records it"""
    divergence_limit: Optional[float] = Field(default=1e6, gt=0)
    """|Q| above this counts as divergence; None = only non-finite values do"""


class GuideConfig(_Section):
    """the rrt arm's guide DQN (paper mode): its random-walk pool and training"""

    pool_size: int = Field(default=5000, ge=0)
    """random-walk transitions the guide DQN is trained on (counted in the rrt arm's env steps);
    0 = no guide: the tree grows with a uniform rollout policy (tree.metric euclidean_state only)"""
    updates: Optional[int] = Field(default=None, ge=1)
    """guide training updates; None = learner.updates"""


class TreeConfig(_Section):
    """the RRT forest: its size, rollouts, nearest-node metric, random targets and search"""

    n_samples: int = Field(default=1000, ge=1)
    """N: exactly this many transitions in the forest"""
    rollout_k: int = Field(default=5, ge=1)
    """K: steps per rollout from the nearest node"""
    temperature: float = Field(default=1.0, gt=0)
    """tau of the rollout policy softmax(Q / tau); node features stay softmax(Q) (the paper)"""
    uniform_share: float = Field(default=0.0, ge=0, le=1)
    """share of rollouts that pick their untried actions uniformly instead of by softmax(Q / tau) (drawn per
    rollout); 0 = every rollout follows the guide (the paper). With guide Q = 0 (no guide) both are uniform"""
    metric: Literal["cosine_softmax_q", "euclidean_state"] = "cosine_softmax_q"
    """nearest-node similarity: cosine of softmax-Q (the paper), or Euclidean in the state normalised by the
    bounds (classic RRT; needs no guide)"""
    target: Literal["uniform_state"] = "uniform_state"
    """random target: a uniform hidden state inside the bounds (the paper)"""
    expand: Literal["one", "all"] = "one"
    """one = each rollout step tries one untried action (the paper); all = every untried action of the node,
    each from the restored state and counted as an env step (counterfactual actions for the learner)"""
    inert_try_rate: float = Field(default=1.0, ge=0, le=1)
    """tree.expand = all: the chance that a node tries an inert action (tree.inert_actions: one the env declares
    can never change its state, such as MiniGrid's done, or else one that has never changed a state in this
    forest); 1 = every untried action (no skipping). A learnt one that changes any state is tried everywhere
    again, so a rare but real effect (a key picked up) is found at this rate and then kept. An action left
    untried is marked tried without an env step: the graph gives it the pessimistic leaf value. No effect where
    every action moves the state (the paper envs)"""
    inert_actions: Literal["declared", "learnt"] = "declared"
    """which actions tree.inert_try_rate applies to: declared = those the env's adapter declares can never change
    its state (its `inert_actions`: MiniGrid's done, and pickup, drop and toggle in FourRooms, which holds no
    object), every other action tried at every node; where an adapter declares none, as learnt. learnt = those
    stepped in this forest that never changed a state (a rare effect gated behind another, a door that opens only
    with the key in hand, may then be skipped long before it is found)"""
    revisits: Literal["expand", "skip"] = "expand"
    """a child whose exact hidden state the forest already holds: expand = a node like any other (the paper);
    skip = kept as a transition, never expanded, and its rollout ends there (a graph search's closed set: in a
    discrete env every rollout then reaches new states, and once every node is exhausted the forest resets a
    fresh root, so the roots follow the budget). No effect where states never repeat exactly"""
    n_roots: int = Field(default=1, ge=1)
    """root states per forest, from env.reset with spawned seeds; run.env_steps derives it where each reset seed
    draws its own layout (MiniGrid: one root per 6,250 tree steps)"""
    rollout_batch: int = Field(default=1, ge=1)
    """B rollouts advanced in lockstep to batch their Q forwards; 1 = Algorithm 1 exactly"""
    target_batch: int = Field(default=1024, ge=1)
    """random targets drawn and embedded per batch (one batched Q forward)"""
    search: Literal["exact", "kdtree"] = "exact"
    """nearest-node search: exact = a float32 scan of every node per search (the reference); kdtree = the
    float64 nearest node (the scan's node, tie set and random pick wherever float32 tells the scores apart),
    sublinear in N: a compiled k-d tree. Ties are always broken uniformly at random"""


class BaselineConfig(_Section):
    """the baseline arms: fixed_buffer, dqn, rllib_dqn and sb3_dqn"""

    fixed_buffer_size: Optional[int] = Field(default=None, ge=1)
    """fixed_buffer arm pool size; None = tree.n_samples (same sample budget as the tree)"""
    dqn_env_steps: Optional[int] = Field(default=None, ge=1)
    """dqn arm env steps; None = tree.n_samples"""
    dqn_buffer_capacity: int = Field(default=50_000, ge=1)
    """dqn arm: transitions its circular replay buffer holds"""
    dqn_learning_starts: int = Field(default=0, ge=0)
    """env steps before the first update (updates are spread evenly over the rest)"""
    epsilon_start: float = Field(default=1.0, ge=0, le=1)
    """dqn arm: epsilon of its epsilon-greedy collection at the first env step"""
    epsilon_end: float = Field(default=0.05, ge=0, le=1)
    """dqn arm: epsilon after the decay (<= epsilon_start)"""
    epsilon_fraction: float = Field(default=0.5, gt=0, le=1)
    """share of the dqn arm's env steps over which epsilon decays linearly"""
    rllib_settings: Literal["tuned_example", "ours"] = "tuned_example"
    """rllib_dqn arm: RLlib's own tuned example (rllib/tuned_examples/dqn/cartpole_dqn.py: dueling double DQN,
    prioritized replay, n-step 2-5, its network and schedule) on the standard env, or `ours` = the dqn arm's
    learner, network, initial weights and budget (docs/rllib.md)"""
    sb3_overrides: dict[SB3Key, float] = Field(default_factory=dict)
    """sb3_dqn arm: settings that replace single keys of RL Zoo's tuned ones (e.g. {learning_starts: 100})"""
    sb3_evaluations: Optional[int] = Field(default=None, ge=1)
    """sb3_dqn arm: snapshots after step 0, spread evenly over its env steps; None = as many as the dqn arm
    makes (learner.updates / learner.eval_every, rounded up)"""

    @field_validator("sb3_overrides")
    @classmethod
    def _whole_counts(cls, overrides):
        counts = ("batch_size", "buffer_size", "learning_starts", "target_update_interval", "train_freq",
                  "gradient_steps")
        for key, value in overrides.items():
            if key in counts and value != int(value):
                raise ValueError(f"baselines.sb3_overrides={dict(overrides)!r}: {key} must be a whole number")
        return overrides


class EvalConfig(_Section):
    """the one evaluator: test and validation seeds, episodes, the forest policy"""

    episodes: int = Field(default=100, ge=1)
    """greedy episodes per evaluation, each from its own fixed seed"""
    seed_base: int = Field(default=1_000_000, ge=0)
    """test seeds are seed_base .. seed_base+episodes-1 (the reported scores); training seeds stay below it"""
    validation_episodes: int = Field(default=50, ge=0)
    """greedy episodes per evaluation on the validation seeds, which pick the selected snapshot and
    updates-to-solve; 0 = no validation set (those figures are then not reported)"""
    validation_seed_base: int = Field(default=2_000_000, ge=0)
    """validation seeds are validation_seed_base .. validation_seed_base+validation_episodes-1; they must lie
    above the test seeds (and so above every training seed)"""
    forest_policy: bool = False
    """rrt arm with graph targets: at every evaluation also score the forest policy (the graph's Q at the
    observation's vertex, the network's elsewhere) as phase `forest`; the selected snapshot may be either"""
    forest_radius: Optional[float] = Field(default=None, ge=0)
    """how far (normalised L-inf) the forest policy looks for the nearest vertex of an observation that is not
    one; None = half the median step length (learner.graph_resolution's rule; 0 for grid-valued observations)"""
    forest_memory: bool = True
    """the forest policy also learns from each episode's own steps (LRTA*): a borrowed vertex's action that
    does nothing from here is not repeated (SparsePointMaze seeds 0 / 1, forest policy alone: success
    1.00 / 0.99 with it, 0.68 / 0.47 without); with learner.margin_weight > 0 each repeat of an (observation,
    action) also costs learner.margin (a margin-ranked network's loop is left at once)"""
    paper_style_seed: int = 42
    """the paper's single fixed start for the separately-labelled paper_style figure"""


class ExplorerConfig(_Section):
    """collection: inline or on Ray explorer actors, weight syncs, online mode, restarts"""

    num_actors: int = Field(default=0, ge=0)
    """0 = run inline in the driver without Ray; >0 = that many Ray explorer actors"""
    cpus_per_actor: float = Field(default=1.0, gt=0)
    """CPUs each explorer actor reserves in Ray (fractions let several share a core)"""
    sync_every: int = Field(default=100, ge=1)
    """learner publishes weights every S updates (online mode)"""
    grow_chunk: int = Field(default=250, ge=1)
    """transitions per grow() call (the unit that crosses to the learner; per actor when distributed)"""
    warmup_steps: int = Field(default=0, ge=0)
    """online mode: random-walk steps before the tree starts (counted, learnt on before the first grow)"""
    updates_per_sample: Optional[float] = Field(default=1.0, gt=0)
    """online mode: gradient updates per collected transition; learner.updates is the total, any left run after the
    budget; None = learner.updates spread evenly over the budget (warm-up + tree.n_samples)"""
    max_restarts: int = Field(default=3, ge=0)
    """Ray restarts per explorer actor; each new life is re-seeded, re-synced and logged"""


class Config(_Section):
    """a whole run: one section per concern, each strict (unknown keys are refused)"""

    run: RunConfig = RunConfig()
    env: EnvConfig = EnvConfig()
    network: NetworkConfig = NetworkConfig()
    learner: LearnerConfig = LearnerConfig()
    guide: GuideConfig = GuideConfig()
    tree: TreeConfig = TreeConfig()
    baselines: BaselineConfig = BaselineConfig()
    eval: EvalConfig = EvalConfig()
    explorer: ExplorerConfig = ExplorerConfig()
    _grid_overlay: dict[str, Any] = PrivateAttr(default_factory=dict)  # the keys build_config applied from it

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")

    def __eq__(self, other) -> bool:  # what runs, not how it was resolved (the private overlay record)
        return isinstance(other, Config) and self.to_dict() == other.to_dict()

    __hash__ = None

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


def _format_error(err: ValidationError) -> str:
    e = err.errors()[0]
    field = ".".join(str(p) for p in e["loc"]) or "config"
    msg = e["msg"]
    if e["type"] == "extra_forbidden":
        parent = e["loc"][:-1]
        allowed = _allowed_keys(parent)
        return f"{field}: unknown key (allowed: {', '.join(allowed)})"
    if "value" in e.get("ctx", {}) or e["type"] == "value_error":
        msg = msg.removeprefix("Value error, ")
        return msg if msg.startswith(f"{field}=") else f"{field}: {msg}"
    return f"{field}={e.get('input')!r}: {msg}"


def _allowed_keys(loc: tuple) -> list[str]:
    model: type[BaseModel] = Config
    for part in loc:
        ann = model.model_fields[str(part)].annotation
        model = ann  # sections are plain model annotations
    return sorted(model.model_fields)


def _set_dotted(tree: dict, dotted: str, value: Any) -> None:
    if isinstance(value, dict):  # `--set tree={rollout_k: 3}` merges into the section, key by key
        if not value:
            raise ConfigError(f"{dotted}={{}}: give the keys to set, e.g. {dotted}.KEY=VALUE")
        for k, v in value.items():
            _set_dotted(tree, f"{dotted}.{k}", v)
        return
    keys = dotted.split(".")
    node = tree
    for k in keys[:-1]:
        node = node.setdefault(k, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{dotted}: {k!r} is not a section")
    node[keys[-1]] = value


def parse_override(item: str) -> tuple[str, Any]:
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected key=value, e.g. learner.lr=3e-4")
    key, raw = item.split("=", 1)
    # YAML parsing turns "[1, 2]" into lists and "null" into None; pydantic then casts scalars.
    try:
        value = yaml.safe_load(raw) if raw.strip() else raw
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


ROOT_STEPS = 6250
"""tree steps per root where each reset seed draws its own layout: 16 roots at 100,000 (DoorKey-8x8, seeds 0-1,
validation success of the forest policy 1.00 / 0.98 against 0.68 / 0.84 with one root; docs/learning.md item 11)"""

BUDGET_RULE = ("run.env_steps=S: tree.n_samples = S - guide.pool_size (run.mode online: S - explorer.warmup_steps); "
               "baselines.dqn_env_steps = "
               "baselines.fixed_buffer_size = S; learner.updates = clamp(S // 8, 2000, 8000); "
               "learner.eval_every = updates // 20; where each reset seed draws its own layout (MiniGrid), "
               f"tree.n_roots = max(1, n_samples // {ROOT_STEPS}) (only where the config leaves them unset)")


def budget_sizes(data: dict[str, Any]) -> dict[str, Any]:
    """The sizes run.env_steps derives (BUDGET_RULE), for the keys `data` leaves unset; {} without a budget."""
    steps = (data.get("run") or {}).get("env_steps") if isinstance(data.get("run"), dict) else None
    if steps is None:
        return {}
    try:
        steps = int(steps)
    except (TypeError, ValueError):
        return {}  # the model's own validation names the bad value
    given = lambda section, key: isinstance(data.get(section), dict) and data[section].get(key) is not None
    # the phase before the tree: the guide's pool, or online (no guide) the warm-up's random walk
    what = "explorer.warmup_steps" if data["run"].get("mode") == "online" else "guide.pool_size"
    section, key = what.split(".")
    default = getattr(ExplorerConfig() if section == "explorer" else GuideConfig(), key)
    try:
        pool = int((data.get(section) or {}).get(key, default)) if isinstance(data.get(section), dict) else default
    except (TypeError, ValueError):
        return {}  # the model's own validation names the bad value
    if steps - pool < 1:
        raise ConfigError(f"run.env_steps={steps}: must exceed {what}={pool} (the tree needs steps of its own)")
    updates = int((data.get("learner") or {}).get("updates")) if given("learner", "updates") else \
        min(max(steps // 8, 2000), 8000)
    derived = {"tree.n_samples": steps - pool, "baselines.dqn_env_steps": steps,
               "baselines.fixed_buffer_size": steps, "learner.updates": updates,
               "learner.eval_every": max(updates // 20, 1)}
    if _draws_layouts(data):  # one exhausted layout at a time teaches nothing about the others: spread the roots
        derived["tree.n_roots"] = max(1, derived["tree.n_samples"] // ROOT_STEPS)
    out = {}
    for dotted, value in derived.items():
        section, key = dotted.split(".")
        if not given(section, key):
            out[dotted] = value
        elif dotted in ("tree.n_samples", "baselines.dqn_env_steps", "baselines.fixed_buffer_size") and \
                str(data[section][key]) != str(value):
            raise ConfigError(f"{dotted}={data[section][key]}: conflicts with run.env_steps={steps} (which sets it "
                              f"to {value}); give one or the other")
    return out


def grid_overlay(data: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any] | None:
    """The dotted keys of `on_grid_observation` to apply (those no override sets), where the env has a grid
    observation; None where there is no overlay to apply (none given, or no grid). The overlay is checked as a
    config of its own either way, so a typo in it is refused on every env."""
    run = data.get("run")
    overlay = run.get("on_grid_observation") if isinstance(run, dict) else None
    if not overlay:
        return None
    if not isinstance(overlay, dict) or not all(isinstance(v, dict) for v in overlay.values()):
        raise ConfigError(f"run.on_grid_observation={overlay!r}: must map sections to keys, e.g. "
                          f"{{network: {{input_features: egocentric}}}}")
    if "on_grid_observation" in overlay.get("run", {}):
        raise ConfigError("run.on_grid_observation.run.on_grid_observation: an overlay cannot hold another")
    try:
        Config.model_validate(overlay)
    except ValidationError as err:
        raise ConfigError(f"run.on_grid_observation.{_format_error(err)}") from None
    if not _env_spec(data).grid_observation:
        return None
    flat = {f"{section}.{key}": value for section, keys in overlay.items() for key, value in keys.items()}
    given = {key for key in overrides} | {f"{key}.{k}" for key, v in overrides.items() if isinstance(v, dict) for k in v}
    return {key: value for key, value in flat.items() if key not in given}


def _env_spec(data: dict[str, Any]):
    from rrt_ray.envs import registry  # late: envs import gymnasium

    env = data.get("env")
    env_id = env.get("id", EnvConfig().id) if isinstance(env, dict) else EnvConfig().id
    return registry.get_spec(str(env_id))  # an unknown id raises its own ConfigError here


def _draws_layouts(data: dict[str, Any]) -> bool:
    return _env_spec(data).layouts


RETIRED = {("eval", "forest_resolution"): None}
"""Fields a later version removed, each at the value that left it alone: a config.yaml saved before then (a run
folder, a checkpoint) still loads, and resumes, where it holds that value; any other value is refused by name."""


def drop_retired(data: dict[str, Any]) -> dict[str, Any]:
    """data without the retired fields that hold their do-nothing value (a copy; the others are left to be refused)."""
    data = copy.deepcopy(data or {})
    for (section, name), inert in RETIRED.items():
        if isinstance(data.get(section), dict) and name in data[section] and data[section][name] == inert:
            del data[section][name]
    return data


ADDED = {("tree", "inert_actions", "inert_try_rate"): "learnt"}
"""Fields a later version added whose default changes what a run does, each with the field every config.yaml saved
before then holds and the value those runs ran with: a resume of one continues as it started."""


def as_it_ran(data: dict[str, Any]) -> dict[str, Any]:
    """A saved run config with each ADDED field it predates set to the value it ran with (a copy)."""
    data = copy.deepcopy(data)
    for (section, name, older), value in ADDED.items():
        part = data.get(section)
        if isinstance(part, dict) and older in part and name not in part:
            part[name] = value
    return data


def build_config(data: dict[str, Any], overrides: dict[str, Any] | None = None) -> Config:
    data = drop_retired(data)
    for key, value in (overrides or {}).items():
        _set_dotted(data, key, value)
    applied = grid_overlay(data, overrides or {})
    if applied is not None:
        for key, value in applied.items():
            _set_dotted(data, key, value)
        data["run"]["on_grid_observation"] = {}  # applied: the saved config holds the outcome, so a resume cannot redo it
    for key, value in budget_sizes(data).items():  # written out: the saved config says what ran
        _set_dotted(data, key, value)
    try:
        cfg = Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_error(err)) from None
    cfg._grid_overlay = applied or {}
    _check_cross_fields(cfg)
    return cfg


def _check_cross_fields(cfg: Config) -> None:
    from rrt_ray.envs import registry  # late: envs import gymnasium

    spec = registry.get_spec(cfg.env.id)  # raises ConfigError for unknown ids
    dim = spec.state_dim
    for name in ("state_low", "state_high"):
        bounds = getattr(cfg.env, name)
        if bounds is not None and len(bounds) != dim:
            raise ConfigError(
                f"env.{name}={bounds!r}: needs {dim} values for {cfg.env.id} (its hidden state has {dim} dimensions)"
            )
    if (cfg.env.state_low is None) != (cfg.env.state_high is None):
        raise ConfigError("env.state_low/env.state_high: give both or neither")
    if cfg.env.state_low is not None and any(
        lo >= hi for lo, hi in zip(cfg.env.state_low, cfg.env.state_high)
    ):
        raise ConfigError(f"env.state_low={cfg.env.state_low!r}: every bound must be below env.state_high")
    if cfg.tree.inert_try_rate < 1 and cfg.tree.expand != "all":
        raise ConfigError(f"tree.inert_try_rate={cfg.tree.inert_try_rate}: skips the untried actions that "
                          f"tree.expand='all' would step; with tree.expand={cfg.tree.expand!r} it must be 1")
    if cfg.guide.pool_size == 0 and cfg.tree.metric != "euclidean_state":
        raise ConfigError(f"guide.pool_size=0: a forest without a guide needs tree.metric='euclidean_state' "
                          f"(got {cfg.tree.metric!r}; the Q metrics embed nodes with the guide's Q)")
    if cfg.learner.target == "graph" and cfg.run.mode == "online":
        raise ConfigError(f"learner.target={cfg.learner.target!r}: in run.mode='online' the newest transitions have "
                          f"no graph value yet; use 'td_graph_bound' (TD where the graph has none) or 'td'")
    if cfg.learner.restarts > 1 and cfg.run.mode == "online":
        raise ConfigError(f"learner.restarts={cfg.learner.restarts}: more learners on one fixed forest is "
                          f"run.mode='paper' only (an online learner is the one the explorers follow); use 1")
    rllib = [a for a in cfg.run.arms if a.startswith("rllib")]
    if cfg.network.input_features != "none" and rllib:
        raise ConfigError(f"network.input_features={cfg.network.input_features!r}: our arms only; RLlib's MLP has no "
                          f"such layer (drop {', '.join(rllib)} from run.arms)")
    if cfg.network.input_features == "egocentric" and not spec.grid_observation:
        raise ConfigError(f"network.input_features='egocentric': {cfg.env.id} has no grid observation to centre on "
                          f"its agent (allowed for the MiniGrid ids; else 'none' or 'fourier')")
    graph = cfg.learner.target in ("graph", "td_graph_bound")  # their bound may come from the pool's rewards
    if cfg.eval.forest_policy and not graph:
        raise ConfigError(f"eval.forest_policy=True: the forest policy acts by graph values; needs learner.target "
                          f"'graph' or 'td_graph_bound' (got {cfg.learner.target!r})")
    if cfg.learner.margin_weight > 0 and not graph:
        raise ConfigError(f"learner.margin_weight={cfg.learner.margin_weight}: the goal paths come from graph values; "
                          f"needs learner.target 'graph' or 'td_graph_bound' (got {cfg.learner.target!r})")
    if cfg.learner.target != "td" and not spec.deterministic:
        raise ConfigError(f"learner.target={cfg.learner.target!r}: graph targets need a deterministic env "
                          f"and {cfg.env.id} is not registered as one (EnvSpec.deterministic)")
    ev = cfg.eval
    if ev.validation_episodes > 0 and ev.validation_seed_base < ev.seed_base:
        raise ConfigError(f"eval.validation_seed_base={ev.validation_seed_base}: must be >= eval.seed_base={ev.seed_base} "
                          f"(training resets draw seeds below eval.seed_base)")
    if ev.validation_episodes > 0 and ev.validation_seed_base < ev.seed_base + ev.episodes:
        raise ConfigError(f"eval.validation_seed_base={ev.validation_seed_base}: validation seeds "
                          f"{ev.validation_seed_base}..{ev.validation_seed_base + ev.validation_episodes - 1} overlap the "
                          f"test seeds {ev.seed_base}..{ev.seed_base + ev.episodes - 1}; must be >= {ev.seed_base + ev.episodes}")
    if cfg.baselines.epsilon_end > cfg.baselines.epsilon_start:
        raise ConfigError(
            f"baselines.epsilon_end={cfg.baselines.epsilon_end}: must be <= baselines.epsilon_start={cfg.baselines.epsilon_start}"
        )
    if cfg.env.reward_shaping != "none" and not registry.shapes(spec):
        raise ConfigError(f"env.reward_shaping={cfg.env.reward_shaping!r}: not defined for {cfg.env.id} "
                          f"(its adapter has no shaping_bonus)")


CONFIGS_DIR = Path(__file__).resolve().parent / "configs"
"""the shipped configs (package data; in a checkout, a link to the top-level configs/ folder)"""


def shipped_configs() -> dict[str, Path]:
    """Every shipped config by name: `cartpole_quick`, `best/cartpole`, `sweeps/quick_k` -> its file."""
    if not CONFIGS_DIR.is_dir():
        return {}
    return {p.relative_to(CONFIGS_DIR).with_suffix("").as_posix(): p for p in sorted(CONFIGS_DIR.rglob("*.yaml"))}


def resolve_config(ref: str | Path, kind: str = "config") -> Path:
    """A config (kind 'config') or sweep (kind 'sweep') file: `ref` itself when it is a file, else the
    shipped one it names (`cartpole_quick` = configs/cartpole_quick.yaml, `best/cartpole`, or a bare name
    found in one sub-folder; a sweep name looks in sweeps/ first, a config name never does)."""
    path = Path(ref)
    if path.is_file():
        return path
    names = shipped_configs()
    key = path.as_posix().removesuffix(".yaml").removeprefix("configs/")
    if key in names:
        return names[key]
    found = [n for n in names if "/" in n and n.rsplit("/", 1)[1] == key]
    sweeps = [n for n in found if n.startswith("sweeps/")]
    found = (sweeps or found) if kind == "sweep" else [n for n in found if n not in sweeps]
    if len(found) == 1:
        return names[found[0]]
    if found:
        raise ConfigError(f"{kind}: {str(ref)!r} is ambiguous: {', '.join(found)}")
    raise ConfigError(f"{kind}: {str(ref)!r} not found, neither a file nor a shipped {kind} name "
                      f"(`rrt-ray configs` lists the names)")


class _UniqueKeyLoader(yaml.SafeLoader):
    """safe_load, except that a key given twice in one mapping is an error (PyYAML keeps the last silently)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                twice = key in seen
                seen.add(key)
            except TypeError:  # an unhashable key: SafeLoader reports it itself
                continue
            if twice:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        return super().construct_mapping(node, deep)


def read_yaml(path: str | Path, what: str) -> Any:
    """A YAML file's data (None when empty), or one ConfigError line naming the file and what is wrong."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{what}: {path} is not UTF-8 text (byte 0x{err.object[err.start]:02x} at offset "
                          f"{err.start}); save it as UTF-8") from None
    except OSError as err:
        raise ConfigError(f"{what}: {path} cannot be read ({err.strerror or err})") from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # a yaml.SafeLoader subclass: no object tags
    except yaml.YAMLError as err:
        where = getattr(err, "problem_mark", None)
        at = f" at line {where.line + 1}, column {where.column + 1}" if where is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{what}: {path} is not valid YAML ({problem}{at})") from None


def load_config(path: str | Path, overrides: list[str] | dict[str, Any] | None = None, *,
                saved_run: bool = False) -> Config:
    """Load a config file, or a shipped config by name (see `resolve_config`), with overrides. saved_run: a run
    folder's own config.yaml (a resume): fields added since it was written take the value it ran with (ADDED)."""
    path = resolve_config(path)
    data = read_yaml(path, "config")
    if data is None:
        raise ConfigError(f"config: {path} is empty (give the sections to set; an explicit `{{}}` runs every default)")
    if not isinstance(data, dict):
        raise ConfigError(f"config: {path} must hold a mapping of sections, got {type(data).__name__}")
    if saved_run:
        data = as_it_ran(data)
    if isinstance(overrides, list):
        overrides = dict(parse_override(o) for o in overrides)
    return build_config(data, overrides)
