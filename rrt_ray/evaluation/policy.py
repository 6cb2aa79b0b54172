"""A policy to keep: the file every arm leaves in RUN/policies/<arm>.npz, its loader, and `rrt-ray eval`.

    save_policy / read_policy   one .npz, no pickle: the policy's arrays plus one JSON header entry
    register_kind               how a `kind` turns its arrays into obs -> Q values (`mlp_q` built in)
    Policy                      obs -> action (one obs -> int, a batch -> array), with its header
    load_policy                 a run folder's policy (`rrt_ray.load_policy`)
    score_policy                the run's own evaluator on a policy (`rrt-ray eval`)

File layout (format `rrt-ray-policy`, version 1): entries `array/<name>` hold the kind's arrays;
`__policy__` is the UTF-8 JSON header (kind, env id, obs_dim, n_actions, the kind's spec, the arm,
the row it was selected at, how it was selected); `__sha256__` digests every other entry, so a torn
or altered file is refused. A kind is a loader in `KINDS` keyed by the header's `kind`: another
policy (the forest's graph values, say) adds its own arrays and loader and leaves the rest as it is.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from rrt_ray.errors import ConfigError

FORMAT, VERSION = "rrt-ray-policy", 1
DIR = "policies"
_HEADER, _SHA, _ARRAY = "__policy__", "__sha256__", "array/"

QFn = Callable[[np.ndarray], np.ndarray]
KINDS: dict[str, Callable[[dict, dict[str, np.ndarray]], QFn]] = {}
"""kind -> build(header, arrays) -> q(obs (n, obs_dim)) -> values (n, n_actions); the action is the argmax"""


def register_kind(kind: str, build: Callable[[dict, dict[str, np.ndarray]], QFn]) -> None:
    KINDS[kind] = build


def _mlp_q(header: dict, arrays: dict[str, np.ndarray]) -> QFn:
    from rrt_ray.learner.numpy_q import NumpyQ  # the evaluator's own forward, so scores match it exactly

    return NumpyQ(arrays, header["spec"]["activation"])


register_kind("mlp_q", _mlp_q)


def _forest(header: dict, arrays: dict[str, np.ndarray]) -> QFn:
    """The forest's graph values at the observation's vertex, the network (net.* arrays) elsewhere."""
    from rrt_ray.learner.forest_policy import ForestQ
    from rrt_ray.learner.numpy_q import NumpyQ

    net = {k: v for k, v in arrays.items() if not k.startswith("forest.")}
    return ForestQ.from_arrays(arrays, NumpyQ(net, header["spec"]["activation"]) if net else None)


register_kind("forest", _forest)


class PolicyError(ConfigError):
    """A policy file or run folder that cannot be used: one line naming it and what is wrong."""


@dataclass
class Policy:
    """obs -> greedy action. `header` says what it is (kind, env_id, arm, selected row)."""

    header: dict
    arrays: dict[str, np.ndarray]
    q: QFn
    path: Path | None = None
    _memory: object = field(default=None, init=False, repr=False)  # the episode in progress (reset / observe)
    _last: int | None = field(default=None, init=False, repr=False)

    @property
    def arm(self) -> str | None:
        return self.header.get("arm")

    @property
    def env_id(self) -> str:
        return self.header["env_id"]

    def q_values(self, obs) -> np.ndarray:
        return self.q(np.atleast_2d(np.asarray(obs, np.float32)))

    def reset(self) -> None:
        """Start an episode. A forest policy with an episode memory (`eval.forest_memory`) learns from the steps
        `observe` reports until the next reset, as the evaluator scored it; any other policy ignores both."""
        from rrt_ray.learner.forest_policy import episode_memory

        self._memory = episode_memory(self.q, 1)
        self._last = None

    def observe(self, reward: float, next_obs, terminated: bool) -> None:
        """The step the last single-observation action led to (reward, next observation, terminated)."""
        if self._memory is not None and self._last is not None:
            self._memory.observe(np.zeros(1, np.int64), np.array([self._last]), np.array([float(reward)]),
                                 np.asarray(next_obs, np.float32)[None], np.array([bool(terminated)]))

    def __call__(self, obs):
        """One observation (obs_dim,) -> int; a batch (n, obs_dim) -> int64 array of n actions."""
        obs = np.asarray(obs, np.float32)
        if self._memory is not None and obs.ndim == 1:  # an episode in progress (reset / observe)
            self._last = int(self._memory(np.zeros(1, np.int64), obs[None]).argmax(axis=1)[0])
            return self._last
        actions = self.q(np.atleast_2d(obs)).argmax(axis=1)
        return int(actions[0]) if obs.ndim == 1 else actions.astype(np.int64)


def digest_arrays(entries: dict[str, np.ndarray]) -> str:
    """sha256 over every entry but the digest's own (name, dtype, shape, bytes): policy files and checkpoints."""
    h = hashlib.sha256()
    for key in sorted(k for k in entries if k != _SHA):
        a = np.ascontiguousarray(entries[key])
        h.update(f"{key}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_policy(path: Path, *, kind: str, arrays: dict[str, np.ndarray], header: dict) -> Path:
    """Write a policy file atomically (tmp + fsync + rename); the kind must be registered."""
    if kind not in KINDS:
        raise ValueError(f"policy kind {kind!r}: not registered (known: {', '.join(sorted(KINDS))})")
    head = {"format": FORMAT, "version": VERSION, "kind": kind, **header, "arrays": sorted(arrays)}
    entries = {f"{_ARRAY}{k}": np.asarray(v) for k, v in arrays.items()}
    if any(a.dtype == object for a in entries.values()):
        raise TypeError("policy: object arrays would need pickle")
    entries[_HEADER] = np.frombuffer(json.dumps(head).encode(), np.uint8)
    entries[_SHA] = np.frombuffer(digest_arrays(entries).encode(), np.uint8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **entries)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def read_policy(path: Path) -> Policy:
    """A policy file, checked against its digest; PolicyError if it is missing, torn, altered or unknown."""
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"policy {str(path)!r}: no such file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            entries = {k: npz[k] for k in npz.files}
        header = json.loads(entries[_HEADER].tobytes().decode())
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, UnicodeDecodeError) as err:
        raise PolicyError(f"policy {str(path)!r}: not a readable policy file ({type(err).__name__})") from None
    if header.get("format") != FORMAT or _SHA not in entries:
        raise PolicyError(f"policy {str(path)!r}: not an {FORMAT} file")
    if entries[_SHA].tobytes().decode(errors="replace") != digest_arrays(entries):
        raise PolicyError(f"policy {str(path)!r}: contents do not match their sha256 (torn or altered)")
    if header.get("version", 0) > VERSION:
        raise PolicyError(f"policy {str(path)!r}: format version {header['version']} (this rrt-ray reads "
                          f"up to {VERSION}; upgrade rrt-ray)")
    kind = header.get("kind")
    if kind not in KINDS:
        raise PolicyError(f"policy {str(path)!r}: kind={kind!r} is not known here (known: {', '.join(sorted(KINDS))})")
    arrays = {k[len(_ARRAY):]: v for k, v in entries.items() if k.startswith(_ARRAY)}
    return Policy(header=header, arrays=arrays, q=KINDS[kind](header, arrays), path=path)


def mlp_q_file(path: Path, *, weights: dict[str, np.ndarray], cfg, obs_dim: int, n_actions: int, arm: str,
               row: dict, selection: str, input_affine: tuple | None = None, forest=None) -> Path:
    """An `mlp_q` policy: the weights as the evaluator scored them (any input scaling already folded into
    net.0, so they act on raw observations), the network spec, and the row they were selected at."""
    spec = {"hidden": list(cfg.network.hidden), "activation": cfg.network.activation,
            "input_norm": cfg.network.input_norm, "input_scaling": "folded into net.0 (acts on raw observations)"}
    if input_affine is not None:  # what was folded in: x_scaled = (x - offset) * scale
        spec["input_offset"], spec["input_scale"] = [np.asarray(a, np.float64).tolist() for a in input_affine]
    header = {"env_id": cfg.env.id, "obs_dim": int(obs_dim), "n_actions": int(n_actions), "spec": spec, "arm": arm,
              "selection": selection, "selected": selected_fields(row),
              "eval": {k: getattr(cfg.eval, k) for k in ("episodes", "seed_base", "validation_episodes",
                                                          "validation_seed_base")}}
    arrays = {k: np.asarray(v) for k, v in weights.items()}
    if forest is not None:  # a forest policy (learner.forest_policy.ForestQ) over these weights
        spec["forest"] = "graph values at the observation's vertex where it knows a path, the network elsewhere"
        return save_policy(path, kind="forest", arrays={**arrays, **forest.arrays()}, header=header)
    return save_policy(path, kind="mlp_q", arrays=arrays, header=header)


def selected_fields(row: dict) -> dict:
    def num(key):
        v = row.get(key)
        return None if v is None else float(v)

    return {"phase": row.get("phase"), "updates": int(row["updates"]), "env_steps": int(row.get("env_steps", 0)),
            "val_mean": num("eval/val_return_mean"), "test_mean": num("eval/return_mean"),
            "test_std": num("eval/return_std")}


# -- a run folder's policies -----------------------------------------------------------------------
def run_policies(run_dir: Path) -> tuple[dict, dict[str, Path]]:
    """(summary.json, arm -> policy file) of a run folder, in the run's arm order; PolicyError if none."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise PolicyError(f"RUN_DIR={str(run_dir)!r}: no such folder")
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except FileNotFoundError:
        raise PolicyError(f"RUN_DIR={str(run_dir)!r}: no summary.json (not a finished run folder)") from None
    except (OSError, ValueError) as err:
        raise PolicyError(f"RUN_DIR={str(run_dir)!r}: summary.json is unreadable ({type(err).__name__})") from None
    found = {arm: run_dir / a["policy_path"] for arm, a in summary.get("arms", {}).items() if a.get("policy_path")}
    if not found:
        why = ("the run stopped on a divergence before any arm finished" if summary.get("status") == "diverged"
               else "a run from before policies were saved")
        raise PolicyError(f"RUN_DIR={str(run_dir)!r}: no arm saved a policy ({why}; see its summary.json)")
    return summary, found


def pick_arm(summary: dict, found: dict[str, Path], arm: str | None) -> str:
    """`arm`, checked; None: the arm with the best selected validation mean (ties and no validation: the
    first in the run's order), so the choice never looks at the test seeds."""
    if arm is not None:
        if arm not in found:
            listed = sorted(summary.get("arms", {}))
            why = "saved no policy" if arm in listed else "is not an arm of this run"
            raise PolicyError(f"--arm={arm!r}: {why} (arms with a policy: {', '.join(found)})")
        return arm
    best = None
    for name in found:
        v = summary["arms"][name].get("selected_val_mean")
        if v is not None and (best is None or v > summary["arms"][best]["selected_val_mean"]):
            best = name
    return best or next(iter(found))


def load_policy(run_dir, arm: str | None = None) -> Policy:
    """The policy a run saved: obs -> action (numpy in; one obs -> int, a batch -> array of actions).

    arm None: the only arm, or the one whose selected snapshot has the best validation mean."""
    summary, found = run_policies(Path(run_dir))
    return read_policy(found[pick_arm(summary, found, arm)])


def run_config(run_dir: Path):
    from rrt_ray.config import load_config

    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        raise PolicyError(f"RUN_DIR={str(run_dir)!r}: no config.yaml (not a run folder)")
    return load_config(path)


def score_policy(cfg, policy: Policy, episodes: int | None = None, seed_base: int | None = None) -> dict:
    """The run's own evaluator (its config's env and eval seeds; episodes and seed_base overridable) on the
    policy: the same Evaluator the run scored its rows with, validation seeds and all in one batch."""
    from rrt_ray.evaluation.evaluate import Evaluator

    if cfg.env.id != policy.env_id:
        raise PolicyError(f"policy {str(policy.path)!r}: trained on {policy.env_id}, the run's config says {cfg.env.id}")
    ev = cfg.eval.model_copy(update={k: v for k, v in (("episodes", episodes), ("seed_base", seed_base))
                                     if v is not None})
    evaluator = Evaluator(env_cfg=cfg.env, eval_cfg=ev, activation=cfg.network.activation)
    out = evaluator.score(policy.q)
    out["seeds"] = [evaluator.seeds[0], evaluator.seeds[-1]]
    return out


def eval_run(run_dir: Path, *, arm: str | None = None, episodes: int | None = None, seed_base: int | None = None,
             render_to: str | None = None, as_json: bool = False) -> int:
    """`rrt-ray eval`: score each saved policy (or `arm`'s) with the run's evaluator; print one line each.

    At the run's own seeds the score must equal the summary's figure for that snapshot, bit for bit
    (selected_eval_mean; eval_return_mean when the final snapshot was saved): exit 1 if it does not."""
    for name, value, least in (("--episodes", episodes, 1), ("--seed-base", seed_base, 0)):
        if value is not None and value < least:
            raise PolicyError(f"{name}={value}: must be >= {least}")
    if render_to is not None:
        from rrt_ray.evaluation.render import check_render, check_render_target

        check_render_target(Path(render_to))
    summary, found = run_policies(run_dir)
    arms = [pick_arm(summary, found, arm)] if arm is not None else list(found)
    policies = {name: read_policy(found[name]) for name in arms}
    shown = pick_arm(summary, found, arm)
    if render_to is not None:
        check_render(policies[shown].env_id, Path(render_to))  # before any scoring: a bad target costs nothing
    cfg = run_config(run_dir)
    own = episodes in (None, cfg.eval.episodes) and seed_base in (None, cfg.eval.seed_base)
    results, ok = [], True
    for name, policy in policies.items():
        scores = score_policy(cfg, policy, episodes, seed_base)
        entry = summary["arms"][name]
        key = "selected_eval_mean" if policy.header["selection"] == "validation" else "eval_return_mean"
        expected = entry.get(key) if own else None
        same = None if expected is None else scores["eval/return_mean"] == expected
        ok = ok and same is not False
        results.append({"arm": name, "policy_path": entry["policy_path"], "selection": policy.header["selection"],
                        "selected_updates": policy.header["selected"]["updates"], **scores,
                        "summary_key": key, "summary_value": expected, "reproduced": same})
    if render_to is not None:
        from rrt_ray.evaluation.render import render

        results.append({"render": render(policies[shown], Path(render_to), results[0]["seeds"][0]),
                        "arm": shown})
    print(json.dumps(results, indent=2) if as_json else "\n".join(_line(r) for r in results))
    return 0 if ok else 1


def _line(r: dict) -> str:
    if "render" in r:
        d = r["render"]
        return f"{r['arm']}: rendered seed {d['seed']} (return {d['return']:g} in {d['steps']} steps) to {d['path']}"
    lo, hi = r["seeds"]
    head = (f"{r['arm']}: test return {r['eval/return_mean']:.2f} ± {r['eval/return_std']:.2f} over "
            f"{int(r['eval/episodes'])} episodes (seeds {lo}..{hi}); {r['policy_path']}, snapshot at update "
            f"{r['selected_updates']} ({r['selection']})")
    if r["reproduced"] is None:
        return f"{head}; other seeds than the run's, so not compared with its summary"
    verdict = "reproduced exactly" if r["reproduced"] else f"DIFFERS (summary {r['summary_value']!r})"
    return f"{head}; summary {r['summary_key']} {verdict}"
