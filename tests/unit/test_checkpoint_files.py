"""Checkpoint files carry their own sha256: a torn or altered file is refused by name, never half-read."""

import json

import numpy as np
import pytest

from rrt_ray.config import Config
from rrt_ray.runs import checkpoint
from rrt_ray.runs.checkpoint import CorruptCheckpoint


def test_npz_round_trip_and_every_kind_of_damage(tmp_path):
    path = tmp_path / "rrt.npz"
    checkpoint.save_tree(path, {"w": np.arange(100, dtype=np.float32), "n": 3})
    back = checkpoint.load_tree(path)
    np.testing.assert_array_equal(back["w"], np.arange(100, dtype=np.float32))
    assert back["n"] == 3
    data = path.read_bytes()
    for damaged, why in ((data[: len(data) // 2], "not a readable npz"), (b"", "not a readable npz"),
                         (b"PK\x03\x04 junk", "not a readable npz")):
        path.write_bytes(damaged)
        with pytest.raises(CorruptCheckpoint, match=why):
            checkpoint.load_tree(path)
    path.write_bytes(data)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["a0"] = arrays["a0"].copy()
    arrays["a0"][7] = -1.0  # a valid zip whose contents changed
    np.savez(path, **arrays)
    with pytest.raises(CorruptCheckpoint, match="do not match their sha256"):
        checkpoint.load_tree(path)


def test_sealed_yaml_and_arms_json(tmp_path):
    cfg = Config()
    checkpoint.write_sealed_yaml(tmp_path / "config.yaml", cfg.to_yaml())
    assert checkpoint.read_sealed_yaml(tmp_path / "config.yaml") == cfg.to_dict()
    text = (tmp_path / "config.yaml").read_text()
    (tmp_path / "config.yaml").write_text(text.replace("lr: 0.001", "lr: 0.002"))
    with pytest.raises(CorruptCheckpoint, match="sha256"):
        checkpoint.read_sealed_yaml(tmp_path / "config.yaml")
    (tmp_path / "old.yaml").write_text(cfg.to_yaml())  # unsealed: it cannot be told from an edited one
    with pytest.raises(CorruptCheckpoint, match=r"old.yaml: no seal line .* \(torn, edited, or not written by"):
        checkpoint.read_sealed_yaml(tmp_path / "old.yaml")
    ck = checkpoint.RunCheckpoint(tmp_path / "run")
    ck.finish_arm("dqn", {"eval_return_mean": np.float32(9.5)}, [{"updates": 1}], 10, [], buffer_sha256="ab")
    arms = checkpoint.read_arms(ck.dir / "arms.json")
    assert arms["dqn"]["summary"]["eval_return_mean"] == 9.5 and arms["dqn"]["eval_env_steps"] == 10
    assert arms["dqn"]["buffer_sha256"] == "ab"
    legacy = ck.dir.parent / "legacy.json"  # the format before the digest: refused, it could have been edited
    legacy.write_text(json.dumps(arms))
    with pytest.raises(CorruptCheckpoint, match="legacy.json: no sha256 seal"):
        checkpoint.read_arms(legacy)


def _sealed_arms(arms) -> str:
    body = json.dumps(arms, sort_keys=True)
    return json.dumps({"sha256": checkpoint._sha(body), "arms": arms})


def _unsealed_npz(path):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "__sha256__"}
    arrays["a0"] = arrays["a0"].copy()
    arrays["a0"][0] = 99.0  # edited, and nothing left to tell
    np.savez(path, **arrays)


def _edited_arms_without_sha(path):
    arms = json.loads(path.read_text())["arms"]
    arms["dqn"]["summary"]["eval_return_mean"] = 499.0
    path.write_text(json.dumps(arms))


def _torn(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])


# a seal is mandatory: each damage is refused by name, and the folder is left as it was
SEALS = {
    "config-without-seal": (lambda d: (d / "config.yaml").write_text(
        (d / "config.yaml").read_text().rpartition("# sha256: ")[0]), "config.yaml: no seal line"),
    "config-torn": (lambda d: _torn(d / "config.yaml"), "config.yaml: no seal line ('# sha256: ...' at its end), so "
                                                          "its contents cannot be checked (torn"),
    "npz-without-sha": (lambda d: _unsealed_npz(d / "rrt.npz"), "rrt.npz: no __sha256__ entry"),
    "arms-without-sha": (lambda d: _edited_arms_without_sha(d / "arms.json"), "arms.json: no sha256 seal"),
    "arms-empty-dict": (lambda d: (d / "arms.json").write_text("{}"), "arms.json: no sha256 seal"),
    "arms-sealed-empty": (lambda d: (d / "arms.json").write_text(_sealed_arms({})), "arms.json: holds no finished arm"),
    "arms-missing-field": (lambda d: (d / "arms.json").write_text(_sealed_arms({"dqn": {"summary": {}, "rows": []}})),
                           "arms.json: not a map of finished arms (each with buffer_sha256, divergences"),
}


@pytest.mark.parametrize("case", list(SEALS))
def test_every_file_must_carry_its_seal(case, tmp_path):
    cfg = Config()
    ck = checkpoint.RunCheckpoint(tmp_path)
    ck.clear(cfg)
    ck.finish_arm("dqn", {"eval_return_mean": 9.5}, [], 0, [])
    ck.save_loop("rrt", {"w": np.arange(4, dtype=np.float32)})
    damage, expected = SEALS[case]
    damage(ck.dir)
    before = {p: p.read_bytes() for p in ck.dir.iterdir()}
    with pytest.raises(CorruptCheckpoint) as err:
        checkpoint.load_resume(cfg, tmp_path)
    assert expected in str(err.value) and "\n" not in str(err.value), str(err.value)
    assert {p: p.read_bytes() for p in ck.dir.iterdir()} == before


def test_load_resume_reads_everything_and_writes_nothing(tmp_path):
    cfg = Config()
    ck = checkpoint.RunCheckpoint(tmp_path)
    ck.clear(cfg)
    ck.finish_arm("dqn", {"x": 1}, [], 0, [])
    ck.save_loop("rrt", {"received": 5})
    before = {p: p.read_bytes() for p in ck.dir.iterdir()}
    loaded = checkpoint.load_resume(cfg, tmp_path)
    assert set(loaded.finished) == {"dqn"} and loaded.loops["rrt"]["received"] == 5
    (ck.dir / "rrt.npz").write_bytes(b"")
    before[ck.dir / "rrt.npz"] = b""
    with pytest.raises(CorruptCheckpoint, match=r"rrt.npz: not a readable npz file \(0 bytes"):
        checkpoint.load_resume(cfg, tmp_path)
    assert {p: p.read_bytes() for p in ck.dir.iterdir()} == before


def test_a_resume_from_elsewhere_replaces_the_run_folders_checkpoint_whole(tmp_path):
    """A Tune retry resumes its trial's run folder from the last checkpoint it reported; the folder's own
    checkpoint may hold more (the process went on before it died): none of it is mixed into the resume."""
    cfg = Config()
    reported = checkpoint.RunCheckpoint(tmp_path / "reported")
    reported.clear(cfg)
    reported.finish_arm("dqn", {"x": 1}, [], 0, [])
    live = checkpoint.RunCheckpoint(tmp_path / "run")
    live.clear(cfg)
    live.finish_arm("dqn", {"x": 1}, [], 0, [])
    live.save_loop("rrt", {"received": 9})  # written after the reported checkpoint was taken
    loaded = checkpoint.prepare_resume(cfg, tmp_path / "reported", tmp_path / "run")
    assert loaded.loops == {} and set(loaded.finished) == {"dqn"}
    assert {p.name: p.read_bytes() for p in live.dir.iterdir()} == {p.name: p.read_bytes() for p in reported.dir.iterdir()}
    assert checkpoint.load_resume(cfg, tmp_path / "run").loops == {}
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["checkpoint"]  # no .incoming/.replaced left


def test_a_failed_write_leaves_no_tmp_file(tmp_path, monkeypatch):
    """A full disk mid-write: the error goes up, the old file stays, and no 0-byte .tmp is left beside it."""
    import errno
    import os

    from rrt_ray.evaluation.results import atomic_write

    atomic_write(tmp_path / "arms.json", "old")
    checkpoint.save_tree(tmp_path / "rrt.npz", {"n": 1})

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match="No space left"):
        atomic_write(tmp_path / "arms.json", "new")
    with pytest.raises(OSError, match="No space left"):
        checkpoint.save_tree(tmp_path / "rrt.npz", {"n": 2})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arms.json", "rrt.npz"]
    assert (tmp_path / "arms.json").read_text() == "old"


def test_a_checkpoint_from_before_a_field_was_added_or_retired_still_resumes(tmp_path):
    """Upgrading mid-sweep: a trial checkpointed by an older version resumes where the config is the same in effect
    (a field added since, read at its default; a retired field at the value that left it alone), and is refused
    by name where it is not."""
    import yaml

    cfg = Config()
    ck = checkpoint.RunCheckpoint(tmp_path)
    ck.clear(cfg)
    older = cfg.to_dict()
    del older["tree"]["uniform_share"]  # added later, its default drawing nothing
    older["eval"]["forest_resolution"] = None  # retired later; None left the old forest policy at its own rule
    checkpoint.write_sealed_yaml(ck.dir / "config.yaml", yaml.safe_dump(older, sort_keys=False))
    assert checkpoint.load_resume(cfg, tmp_path).config == older
    for path, value in ((("eval", "forest_resolution"), 0.1), (("tree", "uniform_share"), 0.5)):
        changed = yaml.safe_load(yaml.safe_dump(older))
        changed[path[0]][path[1]] = value
        checkpoint.write_sealed_yaml(ck.dir / "config.yaml", yaml.safe_dump(changed, sort_keys=False))
        with pytest.raises(checkpoint.ConfigError, match=rf"differs from the interrupted run's in {'.'.join(path)} "):
            checkpoint.load_resume(cfg, tmp_path)
