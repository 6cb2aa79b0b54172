"""What the report's tables and plots share: state planes, figure style, one arm of one run folder.

`tables` loads the run folders and builds the tables; `plots` draws them; both import this module.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

GRID = 40
"""cells per axis of the fixed state-plane grid that coverage is counted on"""
ARM_COLOURS = {"rrt": "tab:red", "rllib_rrt": "tab:orange", "dqn": "tab:green",
               "rllib_dqn": "tab:purple", "sb3_dqn": "tab:brown", "fixed_buffer": "tab:blue"}
DPI = 120
STYLE = {"font.size": 10, "axes.titlesize": 11, "axes.labelsize": 10, "legend.fontsize": 9,
         "figure.titlesize": 12}


@dataclass(frozen=True)
class StatePlane:
    """Two coordinates of the observation, on fixed bounds (the paper's Figs 3-4 axes)."""

    x_label: str
    y_label: str
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    project: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


STATE_PLANES = {
    "MountainCar-v0": StatePlane("position x (m)", "velocity ẋ (m/step)", (-1.2, 0.6), (-0.07, 0.07),
                                 lambda o: (o[:, 0], o[:, 1])),
    # obs = [cos θ1, sin θ1, cos θ2, sin θ2, θ1', θ2']
    "Acrobot-v1": StatePlane("θ1 (rad)", "θ2 (rad, relative to link 1)", (-math.pi, math.pi), (-math.pi, math.pi),
                             lambda o: (np.arctan2(o[:, 1], o[:, 0]), np.arctan2(o[:, 3], o[:, 2]))),
    "CartPole-v1": StatePlane("cart position x (m)", "pole angle θ (rad)", (-2.4, 2.4), (-0.21, 0.21),
                              lambda o: (o[:, 0], o[:, 2])),
}


@dataclass
class ArmRun:
    """One arm of one run folder."""

    path: Path
    env: str
    arm: str
    seed: int
    config: dict  # the resolved config, flattened to dotted keys
    figures: dict  # final figures (summary.json's arm entry, gaps filled from the evaluation rows)
    rows: pd.DataFrame  # this arm's evaluation rows, guide phase included
    threshold: float | None
    buffer: dict | None


def _show(v) -> str:
    return v if isinstance(v, str) else json.dumps(v)


def _pct(x: float) -> str:
    if math.isnan(x):
        return "n/a"
    return f"{100 * x:.1f}%" if x >= 0.01 or x == 0 else f"{100 * x:.3g}%"
