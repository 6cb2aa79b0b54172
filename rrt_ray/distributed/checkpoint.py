"""Checkpoints under RUN_DIR/checkpoint/, written atomically (tmp + os.replace), loaded without pickle.

    config.yaml   the run's config (a resume must match it)
    arms.json     every finished arm: its summary entry and evaluation rows (a resumed run skips it)
    <arm>.npz     the online loop at its last loop boundary: learner (torch.save bytes, read back with
                  weights_only=True), buffer, minibatch RNG, last published weights, each explorer's
                  forest and RNG, counters, rows. Arrays are npz entries; the rest is one JSON entry.
Paper-mode phases and the baselines are not checkpointed inside: a resumed run reruns an
unfinished one from its start (inline, that reproduces it exactly: every stream is seeded).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

from rrt_ray.config import ConfigError
from rrt_ray.distributed.collect import RESTARTS
from rrt_ray.evaluation.results import atomic_write

DIR = "checkpoint"
_META = "__meta__"
_IGNORED = {("run", "progress"), ("run", "out_dir")}  # may differ between a run and its resume


# -- nested dict <-> npz, no pickle ----------------------------------------------------------------
def pack(tree) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {}

    def walk(x):
        if isinstance(x, np.ndarray):
            if x.dtype == object:
                raise TypeError("checkpoint: object arrays would need pickle")
            key = f"a{len(arrays)}"
            arrays[key] = x
            return {"__array__": key}
        if isinstance(x, dict):
            return {"__dict__": [[str(k), walk(v)] for k, v in x.items()]}  # keeps non-str keys' order
        if isinstance(x, (list, tuple)):
            return [walk(v) for v in x]
        if isinstance(x, np.generic):
            return x.item()
        return x

    arrays[_META] = np.frombuffer(json.dumps(walk(tree)).encode(), np.uint8)
    return arrays


def unpack(npz) -> object:
    def walk(x):
        if isinstance(x, dict):
            if "__array__" in x:
                return npz[x["__array__"]]
            return {k: walk(v) for k, v in x["__dict__"]}
        if isinstance(x, list):
            return [walk(v) for v in x]
        return x

    return walk(json.loads(npz[_META].tobytes().decode()))


def save_tree(path: Path, tree) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **pack(tree))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)  # a crash mid-write leaves the previous checkpoint intact


def load_tree(path: Path):
    with np.load(path, allow_pickle=False) as npz:
        return unpack({k: npz[k] for k in npz.files})


# -- the run's checkpoint folder -------------------------------------------------------------------
class RunCheckpoint:
    def __init__(self, run_dir: Path):
        self.dir = Path(run_dir) / DIR
        self.dir.mkdir(parents=True, exist_ok=True)

    def clear(self, cfg) -> None:
        """A fresh run in a reused folder must not resume from an older run's state."""
        for p in self.dir.iterdir():
            p.unlink()
        atomic_write(self.dir / "config.yaml", cfg.to_yaml())  # what a resume is checked against

    def finished(self) -> dict:
        path = self.dir / "arms.json"
        return json.loads(path.read_text()) if path.exists() else {}

    def finish_arm(self, arm: str, summary: dict, rows: list[dict], eval_env_steps: int,
                   restart_events: list[dict]) -> None:
        done = self.finished()
        done[arm] = {"summary": summary, "rows": rows, "eval_env_steps": eval_env_steps,
                     "restart_events": restart_events}
        atomic_write(self.dir / "arms.json", json.dumps(done, default=_jsonable))
        loop = self.dir / f"{arm}.npz"
        if loop.exists():
            loop.unlink()  # the arm is done: its loop state is no longer needed

    def save_loop(self, arm: str, tree) -> None:
        save_tree(self.dir / f"{arm}.npz", tree)

    def load_loop(self, arm: str):
        path = self.dir / f"{arm}.npz"
        return load_tree(path) if path.exists() else None


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"cannot store {type(x).__name__} in a checkpoint")


def checkpoint_dir(resume: Path) -> Path:
    """`resume` is a run folder (holding checkpoint/) or a checkpoint folder itself (as Tune hands back)."""
    return resume / DIR if (resume / DIR).is_dir() else resume


def prepare_resume(cfg, resume: Path, run_dir: Path) -> None:
    """Refuse a config that differs from the interrupted run's; carry its checkpoint into run_dir."""
    import yaml

    src = checkpoint_dir(resume)
    saved_path = src / "config.yaml"
    if not saved_path.is_file():
        raise ConfigError(f"--resume {str(resume)!r}: no checkpoint there (expected {DIR}/config.yaml)")
    saved = yaml.safe_load(saved_path.read_text())
    diff = [k for k in _diff(saved, cfg.to_dict()) if tuple(k.split(".")) not in _IGNORED]
    if diff:
        raise ConfigError(f"--resume {str(resume)!r}: the config differs from the interrupted run's in "
                          f"{', '.join(diff)} (resume with the same config)")
    dst = run_dir / DIR
    if src.resolve() != dst.resolve():
        shutil.copytree(src, dst, dirs_exist_ok=True)
    if (resume / "buffers").is_dir() and resume.resolve() != run_dir.resolve():
        shutil.copytree(resume / "buffers", run_dir / "buffers", dirs_exist_ok=True)


def _diff(a, b, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def replay_rows(recorder, rows: list[dict]) -> None:
    """Rows from a checkpoint: back into the CSV, not reported (to Tune, say) a second time."""
    on_row, recorder.on_row = recorder.on_row, None
    try:
        for row in rows:
            recorder.log(row)
    finally:
        recorder.on_row = on_row


# -- the online loop's state -----------------------------------------------------------------------
def save_online(ctx, arm: str, *, learner, buffer, rng, published, pool, received: int, lag, rows, t0: float) -> None:
    ctx.checkpoint.save_loop(arm, {
        "learner": np.frombuffer(learner.save(), np.uint8),
        "buffer": buffer.state_dict(),
        "rng": rng.bit_generator.state,
        "published": {"version": int(published[0]), "weights": published[1]},
        "workers": pool.call("get_state"),
        "restarts": [s.restarts for s in getattr(pool, "slots", [])],
        "restart_events": RESTARTS.events,
        "received": int(received),
        "lag_hist": {str(k): v for k, v in lag.hist.items()},
        "rows": rows,
        "eval_env_steps": int(ctx.evaluator.env_steps),
        "wall_s": time.perf_counter() - t0,
    })


def restore_pool(pool, workers: list[dict], restarts: list[int]) -> None:
    """Each explorer back to its checkpointed forest and RNG (it already holds the published weights)."""
    pool.call_each("set_state", workers)
    for slot, k in zip(getattr(pool, "slots", []), restarts):
        slot.restarts = int(k)  # a later restart continues the deterministic seed sequence


