"""A run's peak memory, estimated from its config before anything is written or allocated.

Every large array a run holds is sized by a config field: the forest and the rrt pool by
tree.n_samples, the baselines' pools by their capacities, the learner's minibatch by learner.batch_size,
the evaluator's lockstep batch by eval.episodes + eval.validation_episodes, the weights by
network.hidden. A run that cannot fit in the machine's available memory is refused with one line
naming the field with the largest share (`--allow-large` skips the check): numpy would otherwise
fail only after the run folder was written, or the kernel would kill the process without a word.
The figures are estimates (array bytes, plus a rough per-object overhead for Python lists), meant
to catch sizes that are off by orders of magnitude, not to budget a run to the last megabyte.
"""

from __future__ import annotations

from dataclasses import dataclass

from rrt_ray.config import Config, ConfigError
from rrt_ray.distributed.ray_start import usable_cpus
from rrt_ray.distributed.tasks import learners_on_ray

_TORCH_COPIES = 5  # online + target network, Adam's two moments, the gradients
_NUMPY_COPIES = 3  # published weights, the evaluator's and an explorer's numpy copies
_DEFAULT_BATCH, _DEFAULT_WIDTH, _DEFAULT_EPISODES = 1000, 512, 150  # the defaults: which factor is out of scale
_PY_EPISODE = 200  # bytes per lockstep evaluation episode in Python lists (its seed, state, tuple, list slots)


@dataclass(frozen=True)
class Part:
    field: str  # the config field that sizes it (named in the refusal)
    label: str  # what it is (named beside the total)
    bytes: float


def _transition_bytes(obs_dim: int) -> int:
    # buffer.UniformReplay: obs + next_obs float32, action/node/parent int64, reward float32, 2 bools, version int32
    return 8 * obs_dim + 8 * 3 + 4 + 2 + 4


def _forest_bytes_per_node(cfg: Config, state_dim: int, obs_dim: int, n_actions: int) -> int:
    # tree.Forest: state float64, obs float32, probs float32, key (feat + 1) float32, tried bools, and
    # parent/elapsed/depth/version/root int32, action int16, reward float32, terminated/truncated bools
    feat = state_dim if cfg.tree.metric == "euclidean_state" else n_actions
    return 8 * state_dim + 4 * obs_dim + 4 * n_actions + (feat + 1) * 4 + n_actions + 5 * 4 + 2 + 4 + 2


def estimate(cfg: Config, *, state_dim: int, obs_dim: int, n_actions: int) -> list[Part]:
    """The parts of the run's peak: the largest arm's pools, plus what every arm holds (weights, batches)."""
    t, b, arms = cfg.tree, cfg.baselines, cfg.run.arms
    per = _transition_bytes(obs_dim)
    arm_parts: dict[str, list[Part]] = {}
    if "rrt" in arms or "rllib_rrt" in arms:
        nodes = t.n_samples + t.n_roots + 1
        rrt = [Part("tree.n_samples", "forest", nodes * _forest_bytes_per_node(cfg, state_dim, obs_dim, n_actions)),
               # the forest's transitions, then the learner's pool they are copied into
               Part("tree.n_samples", "rrt pool", 2 * (t.n_samples + cfg.explorer.warmup_steps) * per),
               Part("guide.pool_size", "guide pool", 2 * cfg.guide.pool_size * per)]
        if cfg.learner.restarts > 1 and learners_on_ray(cfg):  # each later learner's task holds its own pool copy
            rrt.append(Part("learner.restarts", "later learners' pools", (cfg.learner.restarts - 1) * t.n_samples * per))
        if t.search == "kdtree":  # float64 points, ids, and leaf boxes of 4 x feat float64 per LEAF(32) points
            feat = state_dim if t.metric == "euclidean_state" else n_actions
            rrt.append(Part("tree.n_samples", "k-d tree index", nodes * (8 * feat + 4 + feat)))
        arm_parts["rrt"] = rrt
    if "fixed_buffer" in arms:
        n = b.fixed_buffer_size or t.n_samples
        arm_parts["fixed_buffer"] = [Part("baselines.fixed_buffer_size" if b.fixed_buffer_size else "tree.n_samples",
                                          "fixed pool", 2 * n * per)]
    if "dqn" in arms or "rllib_dqn" in arms:
        steps = b.dqn_env_steps or t.n_samples
        cap = b.dqn_buffer_capacity if "dqn" in arms else min(b.dqn_buffer_capacity, steps)  # RLlib grows its own
        arm_parts["dqn"] = [Part("baselines.dqn_buffer_capacity", "dqn buffer", cap * per)]
    peak = max(arm_parts.values(), key=lambda ps: sum(p.bytes for p in ps), default=[])
    layers = [obs_dim, *cfg.network.hidden, n_actions]
    params = sum(i * o + o for i, o in zip(layers, layers[1:]))
    width = sum(cfg.network.hidden) + n_actions
    copies = _TORCH_COPIES + _NUMPY_COPIES + cfg.explorer.num_actors
    episodes = cfg.eval.episodes + cfg.eval.validation_episodes
    batch, wide = cfg.learner.batch_size, width / _DEFAULT_WIDTH  # activations: blame the factor furthest out
    eval_field = "eval.episodes" if cfg.eval.episodes >= cfg.eval.validation_episodes else "eval.validation_episodes"
    return [*peak,
            Part("network.hidden", "network weights", 4 * params * copies),
            # the sampled minibatch (its slot ids, obs, next_obs...), then the activations kept for the backward
            # pass of the online net and the target net's forward on next_obs
            Part("learner.batch_size", "learner batch", batch * (8 + 2 * per)),
            Part("learner.batch_size" if batch / _DEFAULT_BATCH >= wide else "network.hidden", "learner activations",
                 batch * 4 * 4 * width),
            Part(eval_field, "evaluation batch", episodes * (_PY_EPISODE + 8 * state_dim + 8 * obs_dim)),
            Part(eval_field if episodes / _DEFAULT_EPISODES >= wide else "network.hidden", "evaluation activations",
                 episodes * 4 * 2 * width)]


def available_bytes() -> int | None:
    """Memory the run may still take: psutil's `available` where installed, else /proc/meminfo's MemAvailable."""
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except ImportError:
        pass
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None  # unknown (not Linux, no psutil): nothing to compare with


def size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} PiB"


def _value(cfg: Config, dotted: str):
    node = cfg
    for key in dotted.split("."):
        node = getattr(node, key)
    return node


def check_memory(cfg: Config, allow_large: bool = False, available: int | None = None,
                 hint: str = "lower it or pass --allow-large") -> list[Part]:
    """Refuse (one ConfigError line) a run whose estimated peak exceeds the available memory."""
    from rrt_ray.envs import make_env  # builds the env: its spaces give the array widths

    env = make_env(cfg.env)
    parts = estimate(cfg, state_dim=env.state_dim, obs_dim=env.obs_dim, n_actions=env.n_actions)
    if allow_large:
        return parts
    available = available_bytes() if available is None else available
    total = sum(p.bytes for p in parts)
    if available is None or total <= available:
        return parts
    by_field: dict[str, float] = {}
    for p in parts:
        by_field[p.field] = by_field.get(p.field, 0.0) + p.bytes
    field = max(by_field, key=by_field.get)
    top = max((p for p in parts if p.field == field), key=lambda p: p.bytes)
    raise ConfigError(f"{field}={_value(cfg, field)!r}: the run would need ~{size(total)} ({top.label} "
                      f"{size(top.bytes)}), {size(available)} available; {hint}")


def check_actors(cfg: Config) -> None:
    """More explorer actors than a local Ray instance has CPUs for: Ray would wait for them forever.

    Only where this run starts Ray itself; an existing cluster (RAY_ADDRESS, or Ray already up, as in a Tune
    trial) may have more CPUs or add nodes, and RayPool says what it is waiting for instead."""
    import os
    import sys

    e = cfg.explorer
    if e.num_actors == 0 or os.environ.get("RAY_ADDRESS"):
        return
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        return
    cpus = usable_cpus()
    need = e.num_actors * e.cpus_per_actor
    if need > cpus:
        raise ConfigError(f"explorer.num_actors={e.num_actors}: {e.num_actors} actors x explorer.cpus_per_actor="
                          f"{e.cpus_per_actor:g} need {need:g} CPUs, and the local Ray instance gets the {cpus} this "
                          f"process may use; lower explorer.num_actors, or share cores with explorer.cpus_per_actor="
                          f"{cpus / e.num_actors:.3g}")


def check_writable(folder, flag: str = "--out", min_free: int = 1 << 20) -> None:
    """A run folder that cannot be created or written, or a full disk: one line now, not an OSError mid-run.

    Probed by creating (and removing) a file in the folder or its nearest existing parent, since os.access
    says yes to root even on a read-only mount; nothing stays behind."""
    import errno
    import os
    import shutil
    import tempfile
    from pathlib import Path

    folder = Path(folder)
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        fd, name = tempfile.mkstemp(prefix=".rrt-ray-probe-", dir=probe)
        os.close(fd)
        os.unlink(name)
        free = shutil.disk_usage(probe).free
    except OSError as err:
        why = os.strerror(err.errno) if err.errno else str(err)
        raise ConfigError(f"{flag} {str(folder)!r}: cannot write in {str(probe)!r} ({why}); give a folder you "
                          f"can write to") from None
    if free < min_free:
        raise ConfigError(f"{flag} {str(folder)!r}: the disk holding {str(probe)!r} is full ({size(free)} free; "
                          f"{os.strerror(errno.ENOSPC)})")
