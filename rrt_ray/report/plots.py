"""The report's PNGs: convergence curves (a band over seeds) and state-coverage density maps."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd

from rrt_ray.report.common import ARM_COLOURS, DPI, GRID, STATE_PLANES, STYLE, ArmRun, _pct, _show


def _slug(kind: str, env: str, fields: list[str], values: tuple) -> str:
    tail = "".join(f"_{f}={_show(json.loads(v))}" for f, v in zip(fields, values))
    return re.sub(r"[^A-Za-z0-9._=-]+", "-", f"{kind}_{env}{tail}").strip("-") + ".png"


def _combo_title(fields: list[str], values: tuple) -> str:
    return ", ".join(f"{f}={_show(json.loads(v))}" for f, v in zip(fields, values))


def _mean_band(curves: list[pd.Series]):
    """Seeds' curves on the union of their x values (each interpolated inside its own range): mean, min, max."""
    grid = np.unique(np.concatenate([c.index.to_numpy(np.float64) for c in curves]))
    ys = np.full((len(curves), len(grid)), np.nan)
    for i, c in enumerate(curves):
        x = c.index.to_numpy(np.float64)
        inside = (grid >= x[0]) & (grid <= x[-1])
        ys[i, inside] = np.interp(grid[inside], x, c.to_numpy(np.float64))
    return grid, np.nanmean(ys, 0), np.nanmin(ys, 0), np.nanmax(ys, 0)


def _curve(rows: pd.DataFrame, x: str) -> pd.Series:
    return rows.dropna(subset=[x, "eval/return_mean"]).groupby(x, sort=True)["eval/return_mean"].last()


def _draw_line(ax, curves, colour, label, **kw):
    curves = [c for c in curves if len(c)]
    if not curves:
        return
    x, mean, lo, hi = _mean_band(curves)
    ax.plot(x, mean, color=colour, label=label, lw=kw.pop("lw", 1.8), **kw)
    ax.fill_between(x, lo, hi, color=colour, alpha=0.15 if kw.get("ls") is None else 0.07, lw=0)


def _draw_point(ax, rows_per_seed, colour, label, **kw):
    """An offline arm on the env-steps axis: all its steps come before training, so one point (final eval)."""
    xs = [r["env_steps"].max() for r in rows_per_seed]
    ys = [r.sort_values("updates", kind="stable")["eval/return_mean"].iloc[-1] for r in rows_per_seed]
    y = float(np.mean(ys))
    ax.errorbar([np.mean(xs)], [y], yerr=[[y - min(ys)], [max(ys) - y]], fmt=kw.pop("fmt", "o"), color=colour,
                capsize=4, ms=7, label=label, **kw)


def plot_convergence(env: str, groups: dict[str, list[ArmRun]], threshold, title: str, path: Path) -> None:
    from matplotlib import rc_context
    from matplotlib.figure import Figure

    with rc_context(STYLE):
        fig = Figure(figsize=(12, 4.6), dpi=DPI, layout="constrained")
        ax_u, ax_s = fig.subplots(1, 2, sharey=True)
        for i, (arm, group) in enumerate(groups.items()):
            colour = ARM_COLOURS.get(arm, f"C{5 + i % 5}")
            # the first learner's curve (learner.restarts' fresh.2, forest.2, ... would repeat its x values)
            own = [r.rows[(r.rows["phase"] != "guide") & ~r.rows["phase"].astype(str).str.contains(".", regex=False)]
                   for r in group if len(r.rows)]
            guide = [r.rows[r.rows["phase"] == "guide"] for r in group if (r.rows["phase"] == "guide").any()]
            own = [o for o in own if len(o)]
            if not own:
                continue
            label = f"{arm} (n={len(own)})"
            _draw_line(ax_u, [_curve(o, "updates") for o in own], colour, label)
            if all(o["env_steps"].nunique() == 1 for o in own):
                _draw_point(ax_s, own, colour, label + ", offline")
            else:
                _draw_line(ax_s, [_curve(o, "env_steps") for o in own], colour, label)
            if guide:  # the guide's own training (its pool is inside the arm's env steps already)
                _draw_line(ax_u, [_curve(g, "updates") for g in guide], colour, f"{arm} guide (own training)",
                           ls=":", lw=1.2, alpha=0.55)
        for ax in (ax_u, ax_s):
            if threshold is not None:
                ax.axhline(threshold, color="0.3", ls="--", lw=1, label=f"solved (≥ {threshold:g})")
            ax.grid(alpha=0.3)
        ax_u.set(xlabel="gradient updates", ylabel="eval return (greedy, test seeds, mean over episodes)",
                 title="vs gradient updates")
        ax_s.set(xlabel="env steps (all phases)", title="vs env steps (offline arms: one point, all steps before training)")
        ax_s.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        ax_u.legend(loc="best")
        ax_s.legend(loc="best")
        fig.suptitle(f"{env}{' · ' + title if title else ''} — convergence (line: mean over seeds, band: min–max)")
        fig.savefig(path, dpi=DPI)


def plot_coverage(env: str, groups: dict[str, list[ArmRun]], title: str, path: Path) -> bool:
    from matplotlib import rc_context
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    plane = STATE_PLANES[env]
    panels = []
    for arm, group in groups.items():
        bufs = [r.buffer for r in group if r.buffer is not None and r.buffer["counts"] is not None]
        if bufs:
            counts = sum(b["counts"] for b in bufs)
            share = counts / max(sum(b["n"] for b in bufs) - sum(b["outside"] for b in bufs), 1)
            panels.append((arm, bufs, np.ma.masked_equal(share, 0)))
    if not panels:
        return False
    positive = np.concatenate([p[2].compressed() for p in panels])
    norm = LogNorm(vmin=positive.min(), vmax=max(positive.max(), positive.min() * 10))
    xe = np.linspace(*plane.x_range, GRID + 1)
    ye = np.linspace(*plane.y_range, GRID + 1)
    with rc_context(STYLE):
        fig = Figure(figsize=(4.2 * len(panels) + 1.2, 4.6), dpi=DPI, layout="constrained")
        axes = np.atleast_1d(fig.subplots(1, len(panels), sharex=True, sharey=True))
        for ax, (arm, bufs, share) in zip(axes, panels):
            mesh = ax.pcolormesh(xe, ye, share.T, norm=norm, cmap="viridis")
            ax.set_facecolor("0.93")
            cov = np.mean([b["coverage"] for b in bufs])
            wins = [b["winning_ratio"] for b in bufs if b["winning_ratio"] is not None]
            win = _pct(float(np.mean(wins))) if wins else "n/a"
            n = sum(b["n"] for b in bufs)
            outside = sum(b["outside"] for b in bufs)
            extra = f", {_pct(outside / n)} outside grid" if outside else ""
            ax.set_title(f"{arm}\ncoverage {_pct(cov)} · winning-sample ratio {win}\n"
                         f"{n:,} transitions, {len(bufs)} seed(s){extra}")
            ax.set_xlabel(plane.x_label)
            ax.set_xlim(*plane.x_range)
            ax.set_ylim(*plane.y_range)
        axes[0].set_ylabel(plane.y_label)
        fig.colorbar(mesh, ax=list(axes), label="share of transitions per cell (log scale)", shrink=0.9,
                     pad=0.01, fraction=0.03)
        fig.suptitle(f"{env}{' · ' + title if title else ''} — buffer state coverage "
                     f"({GRID}×{GRID} grid on fixed bounds, seeds pooled; grey = never visited)")
        fig.savefig(path, dpi=DPI)
    return True


def plot_all(grouped, out: Path) -> dict[str, dict[str, list[Path]]]:
    """One convergence and one coverage PNG per env and combination of varying values."""
    written: dict[str, dict[str, list[Path]]] = {}
    for env, (fields, groups) in grouped.items():
        combos: dict[tuple, dict[str, list[ArmRun]]] = {}
        for (arm, *values), group in groups.items():
            combos.setdefault(tuple(values), {})[arm] = group
        threshold = next(r.threshold for g in groups.values() for r in g)
        mine = written.setdefault(env, {"convergence": [], "coverage": []})
        for values, by_arm in combos.items():
            title = _combo_title(fields, values)
            path = out / _slug("convergence", env, fields, values)
            plot_convergence(env, by_arm, threshold, title, path)
            mine["convergence"].append(path)
            path = out / _slug("coverage", env, fields, values)
            if env in STATE_PLANES and plot_coverage(env, by_arm, title, path):
                mine["coverage"].append(path)
    return written


# -- entry point -----------------------------------------------------------------------------------
