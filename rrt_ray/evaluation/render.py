"""`rrt-ray eval --render`: one greedy episode of a saved policy, from the first test seed, as a picture.

    out.png   a strip of ~8 frames across the episode (matplotlib), each titled with its step
    out.mp4   every frame, through Gymnasium's RecordVideo (needs moviepy: the `video` extra)
The episode runs in Gymnasium's own env (`render_mode="rgb_array"`), from the same reset seed the
evaluator uses, with the standard reward and time limit.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from rrt_ray.errors import ConfigError

FRAMES = 8


def check_render_target(out: Path) -> str:
    """The target's format ('png' or 'mp4'), checked before anything runs; ConfigError otherwise."""
    out = Path(out)
    fmt = out.suffix.lower().lstrip(".")
    if fmt not in ("png", "mp4"):
        raise ConfigError(f"--render={str(out)!r}: give a .png (a strip of frames) or an .mp4 (a video)")
    if fmt == "mp4" and importlib.util.find_spec("moviepy") is None:
        raise ConfigError(f"--render={str(out)!r}: an .mp4 needs moviepy (pip install 'rrt-ray[video]'); "
                          f"use a .png strip instead")
    if not out.parent.resolve().is_dir():
        raise ConfigError(f"--render={str(out)!r}: folder {str(out.parent)!r} does not exist")
    return fmt


def check_render(env_id: str, out: Path) -> str:
    """Everything a render needs, checked before anything runs: the target's format and the env's render mode."""
    fmt = check_render_target(out)
    _render_env(env_id).close()
    return fmt


def _render_env(env_id: str):
    import gymnasium as gym

    from rrt_ray.config import EnvConfig
    from rrt_ray.envs import make_env

    # pygame.init() (the classic envs' renderer) opens a sound card and a display: rgb_array needs neither
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    adapter = make_env(EnvConfig(id=env_id))  # a plug-in's `module:EnvId`: its module is imported first
    gym_id = adapter.id
    plain = gym.make(gym_id)  # one plain build: its observation space, and the render modes its class declares
    space, modes = plain.observation_space, list(plain.metadata.get("render_modes", []))
    plain.close()
    if not (isinstance(space, gym.spaces.Box) and space.shape == (adapter.obs_dim,)):
        # the policy acts on the adapter's observation (MiniGrid: the state, fully observed), not on this env's
        raise ConfigError(f"--render: env.id={env_id!r}: Gymnasium's env observes a {type(space).__name__}, the "
                          f"policy the adapter's {adapter.obs_dim} values; rendering it is not supported")
    if "rgb_array" not in modes:
        raise ConfigError(f"--render: env.id={env_id!r} has no rgb_array render mode (render_modes: "
                          f"{', '.join(modes) or 'none'}); nothing to draw")
    return gym.make(gym_id, render_mode="rgb_array")


def _episode(env, policy, seed: int, keep_frames: bool) -> tuple[list[np.ndarray], float, int]:
    obs, _ = env.reset(seed=int(seed))
    frames = [env.render()] if keep_frames else []
    total, steps, done = 0.0, 0, False
    policy.reset()  # a forest policy's episode memory, as the evaluator scored it
    while not done:
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        policy.observe(reward, obs, terminated)
        total += float(reward)
        steps += 1
        done = terminated or truncated
        if keep_frames:
            frames.append(env.render())
    return frames, total, steps


def render(policy, out: Path, seed: int) -> dict:
    """Draw one greedy episode from reset(seed) into `out` (.png strip or .mp4); returns its return and length."""
    out = Path(out)
    fmt = check_render_target(out)
    env = _render_env(policy.env_id)
    try:
        if fmt == "png":
            frames, total, steps = _episode(env, policy, seed, keep_frames=True)
            _strip(frames, out, f"{policy.env_id} · {policy.arm} · seed {seed} · return {total:g} in {steps} steps")
        else:
            total, steps = _video(env, policy, seed, out)
    finally:
        env.close()
    return {"path": str(out), "return": total, "steps": steps, "seed": int(seed)}


def _strip(frames: list[np.ndarray], out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks = np.unique(np.linspace(0, len(frames) - 1, min(FRAMES, len(frames))).round().astype(int))
    h, w = frames[0].shape[:2]
    fig, axes = plt.subplots(1, len(picks), figsize=(2.2 * len(picks) * w / h, 2.6), squeeze=False)
    for ax, t in zip(axes[0], picks):
        ax.imshow(frames[t])
        ax.set_title(f"t={t}", fontsize=9)
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    tmp = out.with_name(out.stem + ".tmp" + out.suffix)
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    tmp.replace(out)


def _video(env, policy, seed: int, out: Path) -> tuple[float, int]:
    from gymnasium.wrappers import RecordVideo

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "video"  # a new folder: RecordVideo warns when it reuses one
        rec = RecordVideo(env, video_folder=str(folder), name_prefix="episode", episode_trigger=lambda i: i == 0,
                          disable_logger=True)
        _, total, steps = _episode(rec, policy, seed, keep_frames=False)
        rec.close()  # writes the file
        made = sorted(folder.glob("*.mp4"))
        if not made:
            raise ConfigError(f"--render={str(out)!r}: RecordVideo wrote no video")
        shutil.move(str(made[0]), out)
    return total, steps
