"""Checkpoints under RUN_DIR/checkpoint/, written atomically (tmp + fsync + os.replace), loaded without pickle.

    config.yaml   the run's config (a resume must match it); its last line is `# sha256: <digest of the rest>`
    arms.json     every finished arm: its summary entry and evaluation rows (a resumed run skips it), as
                  {"sha256": <digest of the canonical JSON of "arms">, "arms": {...}}
    policies/     each finished arm's policy file, as RUN/policies/ holds it (a resume puts it back there)
    <arm>.npz     the online loop at its last loop boundary: learner (torch.save bytes, read back with
                  weights_only=True), buffer, minibatch RNG, last published weights, each explorer's
                  forest and RNG, counters, rows. Arrays are npz entries; the rest is one JSON entry;
                  a `__sha256__` entry digests every other entry (name, dtype, shape, bytes).
Every file is checked against its digest when a resume loads it, and a resume loads and checks the whole
checkpoint before it touches the run folder (`load_resume`): a torn or corrupt file is one ConfigError line.
Paper-mode phases and the baselines are not checkpointed inside: a resumed run reruns an
unfinished one from its start (inline, that reproduces it exactly: every stream is seeded).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rrt_ray.config import ConfigError
from rrt_ray.runs.run_files import check_buffers, check_rows, file_sha256  # noqa: F401 (re-exported)
from rrt_ray.evaluation.policy import PolicyError, digest_arrays, read_policy
from rrt_ray.evaluation.results import atomic_write

DIR = "checkpoint"
_META = "__meta__"
_SHA = "__sha256__"
_YAML_SEAL = "# sha256: "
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
    arrays = pack(tree)
    arrays[_SHA] = np.frombuffer(digest_arrays(arrays).encode(), np.uint8)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)  # a crash mid-write leaves the previous checkpoint intact
    except BaseException:  # a full disk, an interrupt: no half-written .tmp left
        tmp.unlink(missing_ok=True)
        raise


class CorruptCheckpoint(ConfigError):
    """A checkpoint file that cannot be read back whole: the message names the file and what is wrong."""


def load_tree(path: Path):
    """A tree written by save_tree, checked against its digest; CorruptCheckpoint if torn or altered."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        size = path.stat().st_size if path.exists() else 0
        raise CorruptCheckpoint(f"{path}: not a readable npz file ({size} bytes; {_short(err)})") from None
    if _META not in arrays:
        raise CorruptCheckpoint(f"{path}: no {_META} entry (not a checkpoint written by rrt-ray)")
    if _SHA not in arrays:  # seals are not optional: an unsealed file cannot be told from an edited one
        raise CorruptCheckpoint(f"{path}: no {_SHA} entry, so its contents cannot be checked (torn, edited, or "
                                f"not written by rrt-ray)")
    if arrays[_SHA].tobytes().decode(errors="replace") != digest_arrays(arrays):
        raise CorruptCheckpoint(f"{path}: contents do not match their sha256 (torn or altered)")
    try:
        return unpack(arrays)
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as err:
        raise CorruptCheckpoint(f"{path}: unreadable {_META} entry ({_short(err)})") from None


def _short(err: Exception) -> str:
    text = str(err).splitlines()[0] if str(err) else ""
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def write_sealed_yaml(path: Path, text: str) -> None:
    atomic_write(path, f"{text}{_YAML_SEAL}{_sha(text)}\n")


def read_sealed_yaml(path: Path) -> dict:
    """A YAML file written by write_sealed_yaml, checked against its seal (an unsealed one is refused)."""
    import yaml

    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise CorruptCheckpoint(f"{path}: not UTF-8 text") from None
    body, sep, digest = text.rpartition(_YAML_SEAL)
    if not sep:
        raise CorruptCheckpoint(f"{path}: no seal line ('{_YAML_SEAL.strip()} ...' at its end), so its contents "
                                f"cannot be checked (torn, edited, or not written by rrt-ray)")
    if digest.strip() != _sha(body):
        raise CorruptCheckpoint(f"{path}: contents do not match their sha256 (torn or altered)")
    try:
        data = yaml.safe_load(body)
    except yaml.YAMLError as err:
        raise CorruptCheckpoint(f"{path}: not valid YAML ({getattr(err, 'problem', None) or _short(err)})") from None
    if not isinstance(data, dict):
        raise CorruptCheckpoint(f"{path}: holds {type(data).__name__}, not a config mapping")
    return data


ARM_KEYS = frozenset({"summary", "rows", "eval_env_steps", "restart_events", "run_wall_s", "divergences",
                      "buffer_sha256"})
"""what a finished arm's checkpoint entry holds; buffer_sha256: the digest of buffers/<arm>.npz (None: no buffer)"""


def _arms_json(arms: dict) -> str:
    body = json.dumps(arms, default=_jsonable, sort_keys=True)
    return json.dumps({"sha256": _sha(body), "arms": json.loads(body)})


def read_arms(path: Path) -> dict:
    """arms.json, checked against its digest ({} when the file does not exist)."""
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CorruptCheckpoint(f"{path}: not valid JSON ({_short(err)})") from None
    if not isinstance(data, dict):
        raise CorruptCheckpoint(f"{path}: not a map of finished arms (a {type(data).__name__})")
    if "sha256" not in data or "arms" not in data:  # seals are not optional: an edited file would be believed
        raise CorruptCheckpoint(f"{path}: no sha256 seal ({{'sha256': ..., 'arms': ...}}), so its contents cannot "
                                f"be checked (edited, or not written by rrt-ray)")
    if data["sha256"] != _sha(json.dumps(data["arms"], sort_keys=True)):
        raise CorruptCheckpoint(f"{path}: contents do not match their sha256 (torn or altered)")
    data = data["arms"]
    if not isinstance(data, dict) or not all(isinstance(v, dict) and ARM_KEYS <= set(v) for v in data.values()):
        raise CorruptCheckpoint(f"{path}: not a map of finished arms (each with {', '.join(sorted(ARM_KEYS))})")
    if not data:
        raise CorruptCheckpoint(f"{path}: holds no finished arm (rrt-ray writes it only as an arm finishes)")
    return data


# -- the run's checkpoint folder -------------------------------------------------------------------
class RunCheckpoint:
    def __init__(self, run_dir: Path, loaded: "Resumed | None" = None):
        """loaded: the checkpoint as load_resume read and checked it (a resume reads nothing twice)."""
        self.dir = Path(run_dir) / DIR
        self.dir.mkdir(parents=True, exist_ok=True)
        self._loops = dict(loaded.loops) if loaded is not None else {}
        self._finished = dict(loaded.finished) if loaded is not None else {}

    def clear(self, cfg) -> None:
        """A fresh run in a reused folder must not resume from an older run's state."""
        for p in self.dir.iterdir():
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        self._loops, self._finished = {}, {}
        write_sealed_yaml(self.dir / "config.yaml", cfg.to_yaml())  # what a resume is checked against

    def finished(self) -> dict:
        return dict(self._finished)

    def finish_arm(self, arm: str, summary: dict, rows: list[dict], eval_env_steps: int,
                   restart_events: list[dict], run_wall_s: float = 0.0, divergences: list[dict] = (),
                   buffer_sha256: str | None = None, policy: str | None = None) -> None:
        """rows: every CSV row the arm wrote (all its phases); run_wall_s: the run's clock when it finished;
        divergences: the run's warn-mode divergences so far (a resume puts them back in the summary);
        buffer_sha256: the digest of the arm's buffers/<arm>.npz, checked by a resume and by `rrt-ray report`;
        policy: the arm's policy file, relative to the run folder (kept here before arms.json names the arm)."""
        if policy is not None:
            _copy_file(self.dir.parent / policy, self.dir / policy)
        buffer = self.dir.parent / "buffers" / f"{arm}.npz"
        if buffer_sha256 is not None and buffer.is_file():  # a copy travels with the checkpoint (a Tune retry)
            _copy_file(buffer, self.dir / "buffers" / f"{arm}.npz")
        done = self.finished()
        done[arm] = json.loads(json.dumps({"summary": summary, "rows": rows, "eval_env_steps": eval_env_steps,
                                           "restart_events": restart_events, "run_wall_s": float(run_wall_s),
                                           "divergences": list(divergences), "buffer_sha256": buffer_sha256},
                                          default=_jsonable))
        atomic_write(self.dir / "arms.json", _arms_json(done))
        self._finished = done
        self._loops.pop(arm, None)
        loop = self.dir / f"{arm}.npz"
        if loop.exists():
            loop.unlink()  # the arm is done: its loop state is no longer needed

    def restore_policy(self, policy: str | None) -> None:
        """A finished arm's policy file back into the run folder (a resume into another folder, or a
        Tune retry that starts from the checkpoint alone, ends with the same files)."""
        if policy is not None:
            _copy_file(self.dir / policy, self.dir.parent / policy)

    def save_loop(self, arm: str, tree) -> None:
        save_tree(self.dir / f"{arm}.npz", tree)

    def load_loop(self, arm: str):
        """The arm's loop state as the resume loaded it (None on a fresh run or when it has none)."""
        return self._loops.get(arm)


def _copy_file(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"cannot store {type(x).__name__} in a checkpoint")


def checkpoint_dir(resume: Path) -> Path:
    """`resume` is a run folder (holding checkpoint/) or a checkpoint folder itself (as Tune hands back)."""
    return resume / DIR if (resume / DIR).is_dir() else resume


@dataclass
class Resumed:
    """A whole checkpoint, read and checked: the saved config, the finished arms, each unfinished loop."""

    config: dict
    finished: dict = field(default_factory=dict)
    loops: dict = field(default_factory=dict)


def load_resume(cfg, resume: Path) -> Resumed:
    """Read and check every checkpoint file and the config against the saved one; write nothing.

    Any failure is one ConfigError line naming the file and what is wrong, raised before the run folder
    is touched (a resume must never destroy what an interrupted run left)."""
    resume = Path(resume)
    src = checkpoint_dir(resume)
    saved_path = src / "config.yaml"
    if not saved_path.is_file():
        raise ConfigError(f"--resume {str(resume)!r}: no checkpoint there (expected {DIR}/config.yaml)")
    try:
        saved = read_sealed_yaml(saved_path)
        finished = read_arms(src / "arms.json")
        loops = {p.stem: load_tree(p) for p in sorted(src.glob("*.npz"))}
        for arm, done in finished.items():  # a finished arm's policy must come back whole
            if done["summary"].get("policy_path"):
                try:
                    read_policy(src / done["summary"]["policy_path"])
                except PolicyError as err:
                    raise CorruptCheckpoint(str(err).replace("policy ", "", 1)) from None
    except CorruptCheckpoint as err:
        raise CorruptCheckpoint(f"--resume {str(resume)!r}: checkpoint file {err}; the folder is left as it was") from None
    diff = [k for k in _diff(saved_as_now(saved), cfg.to_dict()) if tuple(k.split(".")) not in _IGNORED]
    if diff:
        raise ConfigError(f"--resume {str(resume)!r}: the config differs from the interrupted run's in "
                          f"{', '.join(diff)} (resume with the same config)")
    return Resumed(config=saved, finished=finished, loops=loops)


def prepare_resume(cfg, resume: Path, run_dir: Path) -> Resumed:
    """Load and check the checkpoint (load_resume), then carry it into run_dir if it lives elsewhere."""
    loaded = load_resume(cfg, resume)
    # a finished arm's buffer is in the run folder beside the checkpoint (a bare checkpoint folder, as Tune hands
    # back, leaves it in run_dir); a missing or changed one is refused: its arm would not be rerun to remake it
    bare = not (resume / DIR).is_dir()  # a checkpoint folder alone: its own buffer copies stand in
    root = run_dir if bare else resume
    src = checkpoint_dir(resume)
    for problem in check_buffers(root, loaded.finished, fallback=src if bare else None) + check_rows(
            root, cfg.run.arms, loaded.finished):
        raise ConfigError(f"--resume {str(resume)!r}: {problem}; restore the file, or start the run again with "
                          f"--overwrite; the folder is left as it was")
    run_dir.mkdir(parents=True, exist_ok=True)
    src = checkpoint_dir(resume)
    dst = run_dir / DIR
    if src.resolve() != dst.resolve():
        _replace_dir(src, dst)
    if (resume / "buffers").is_dir() and resume.resolve() != run_dir.resolve():
        shutil.copytree(resume / "buffers", run_dir / "buffers", dirs_exist_ok=True)
    for arm in loaded.finished if bare else ():  # a bare checkpoint: its own copies of the finished arms' buffers
        kept = dst / "buffers" / f"{arm}.npz"
        if kept.is_file() and not (run_dir / "buffers" / f"{arm}.npz").is_file():
            _copy_file(kept, run_dir / "buffers" / f"{arm}.npz")
    return loaded


def check_run_config(run_dir: Path) -> None:
    """A resume's run folder: its config.yaml says what the sealed checkpoint copy says, or which file is wrong."""
    from rrt_ray.config import read_yaml

    run_dir = Path(run_dir)
    path = run_dir / "config.yaml"
    data = read_yaml(path, "config")
    try:
        sealed = read_sealed_yaml(run_dir / DIR / "config.yaml")
    except CorruptCheckpoint as err:
        raise CorruptCheckpoint(f"--resume {str(run_dir)!r}: checkpoint file {err}; the folder is left as it was") \
            from None
    diff = [k for k in _diff(sealed, data if isinstance(data, dict) else {}) if tuple(k.split(".")) not in _IGNORED]
    if diff:
        shown = ", ".join(diff[:4]) + (f" and {len(diff) - 4} more" if len(diff) > 4 else "")
        raise ConfigError(f"--resume {str(run_dir)!r}: {path} differs from the checkpoint's sealed copy in {shown} "
                          f"(torn or edited; {DIR}/config.yaml holds the run's config)")


def _replace_dir(src: Path, dst: Path) -> None:
    """dst becomes a copy of src, whole: a file only dst had (written by a process that died after src was
    taken, e.g. a Tune trial's later loop state) must not be mixed into the resumed state. Copied beside
    dst first, so a failed copy leaves dst as it was."""
    incoming, replaced = dst.with_name(dst.name + ".incoming"), dst.with_name(dst.name + ".replaced")
    for stale in (incoming, replaced):
        shutil.rmtree(stale, ignore_errors=True)
    shutil.copytree(src, incoming)
    if dst.exists():
        dst.rename(replaced)
    incoming.rename(dst)
    shutil.rmtree(replaced, ignore_errors=True)


def saved_as_now(saved: dict) -> dict:
    """A checkpoint's config as this version reads it: fields added since it was made at their defaults (which keep
    the old behaviour), and retired ones dropped where they hold the value that left them alone (config.RETIRED)."""
    from rrt_ray.config import Config, drop_retired

    def fill(have: dict, default: dict) -> dict:
        return {**default, **{k: fill(v, default[k]) if isinstance(v, dict) and isinstance(default.get(k), dict)
                              else v for k, v in have.items()}}

    return fill(drop_retired(saved), Config().to_dict())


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
