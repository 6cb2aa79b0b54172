"""Checkpoint files carry their own sha256: a torn or altered file is refused by name, never half-read."""

import json

import numpy as np
import pytest

from rrt_ray.config import Config
from rrt_ray.distributed import checkpoint
from rrt_ray.distributed.checkpoint import CorruptCheckpoint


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
    (tmp_path / "old.yaml").write_text(cfg.to_yaml())  # an unsealed file from an older run is read as it is
    assert checkpoint.read_sealed_yaml(tmp_path / "old.yaml") == cfg.to_dict()
    ck = checkpoint.RunCheckpoint(tmp_path / "run")
    ck.finish_arm("dqn", {"eval_return_mean": np.float32(9.5)}, [{"updates": 1}], 10, [])
    arms = checkpoint.read_arms(ck.dir / "arms.json")
    assert arms["dqn"]["summary"]["eval_return_mean"] == 9.5 and arms["dqn"]["eval_env_steps"] == 10
    legacy = ck.dir.parent / "legacy.json"  # the format before the digest: still read
    legacy.write_text(json.dumps(arms))
    assert checkpoint.read_arms(legacy) == arms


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
