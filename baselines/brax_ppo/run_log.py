"""What a run writes as it trains: progress.csv, TensorBoard scalars, a rich progress bar and
training_curve.png."""

from __future__ import annotations

import csv
import math
import os
import threading
import time
from typing import Any, Sequence

import numpy as np


class RunLog:
    """progress.csv, TensorBoard scalars, the rich progress bar and training_curve.png."""

    def __init__(self, out: str, total_steps: int, start_step: int, console=None, progress: bool = True):
        self.out, self.total_steps = out, total_steps
        self.csv_path = os.path.join(out, "progress.csv")
        self.rows: list[dict[str, Any]] = []
        if os.path.isfile(self.csv_path) and start_step > 0:
            with open(self.csv_path, newline="") as f:
                self.rows = [r for r in csv.DictReader(f) if float(r.get("step") or 0) <= start_step]
        self.lock = threading.Lock()
        self.t0 = time.perf_counter()
        self.time_offset = float(self.rows[-1]["time_s"]) if self.rows and self.rows[-1].get("time_s") else 0.0
        self.last = (start_step, time.perf_counter())
        self.sps = float("nan")
        self.reward = float("nan")
        self.writer = None
        try:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(logdir=os.path.join(out, "tensorboard"))
        except ImportError:  # pragma: no cover - tensorboardX is a dependency
            pass
        self.progress = None
        if progress:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self.progress = Progress(
                TextColumn("[bold]PPO[/bold]"), BarColumn(),
                TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
                TextColumn("{task.fields[sps]} steps/s"), TextColumn("reward {task.fields[reward]}"),
                TextColumn("seg {task.fields[segment]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                console=console or Console(stderr=True), transient=False,
            )
            self.task = self.progress.add_task("train", total=total_steps, completed=start_step, sps="-", reward="-", segment="-")
            self.progress.start()

    def record(self, step: int, metrics: dict[str, Any], extra: dict[str, Any]) -> None:
        """One progress_fn call: `metrics` from Brax, `extra` (segment, rates) from us."""
        with self.lock:
            now = time.perf_counter()
            row: dict[str, Any] = {"step": int(step), "time_s": round(self.time_offset + now - self.t0, 3), **extra}
            for k, v in metrics.items():
                if k.endswith("/learning_rate"):  # Brax logs float(learning_rate): the leg's first rate
                    continue
                try:
                    row[k] = float(np.asarray(v))
                except (TypeError, ValueError):
                    continue
            self.rows.append(row)
            for key in ("episode/sum_reward", "eval/episode_reward"):
                if key in row and math.isfinite(row[key]):
                    self.reward = row[key]
            if step > self.last[0]:
                self.sps = (step - self.last[0]) / max(now - self.last[1], 1e-9)
                self.last = (step, now)
            if self.writer is not None:
                for k, v in row.items():
                    if k not in ("step",) and isinstance(v, float) and math.isfinite(v):
                        self.writer.add_scalar(k, v, int(step))
            if self.progress is not None:
                self.progress.update(self.task, completed=min(step, self.total_steps),
                                     sps=f"{self.sps:,.0f}" if math.isfinite(self.sps) else "-",
                                     reward=f"{self.reward:.3f}" if math.isfinite(self.reward) else "-",
                                     segment=str(extra.get("segment", "-")))

    def flush(self, plot: bool = True) -> None:
        """Rewrite progress.csv (columns: the union over rows) and, with plot, training_curve.png."""
        with self.lock:
            rows = list(self.rows)
        if not rows:
            return
        cols: list[str] = []
        for r in rows:
            for k in r:
                if k not in cols:
                    cols.append(k)
        tmp = self.csv_path + ".tmp"
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols, restval="")
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, self.csv_path)
        if self.writer is not None:
            self.writer.flush()
        if plot:
            plot_training_curve(rows, os.path.join(self.out, "training_curve.png"))

    def close(self) -> None:
        self.flush()
        if self.progress is not None:
            self.progress.stop()
        if self.writer is not None:
            self.writer.close()


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def plot_training_curve(rows: Sequence[dict[str, Any]], path: str) -> None:
    """Episode reward against environment steps: training episodes (mean of the last 100
    finished) and, when run, Brax's deterministic evaluation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.4), dpi=120)
    for key, label, style in (("episode/sum_reward", "training episodes", "-"), ("eval/episode_reward", "evaluation", "o-")):
        pts = [(_float(r.get("step")), _float(r.get(key))) for r in rows]
        pts = [(s, v) for s, v in pts if math.isfinite(s) and math.isfinite(v)]
        if pts:
            s, v = zip(*pts)
            ax.plot(s, v, style, label=label, ms=3)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode reward")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)
