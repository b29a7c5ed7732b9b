"""Every plot of learn in one place: the classifiers' and V-QF's learning curves, the confusion matrices.

matplotlib is imported inside each function (Agg backend), so importing this module is cheap and a
machine without matplotlib still trains (``python -m learn replot`` draws the curves later).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sonarsim.core.atomic import atomic_write

__all__ = ["plot_confusions", "plot_learning_curves", "plot_training_curve"]


def png_if_drawable(png_path: Path) -> Path | None:
    """``png_path``, or None (said on stdout) on a machine without matplotlib, where the figure is
    skipped: the JSON or CSV beside it has the numbers (``python -m learn replot`` draws curves later)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print(f"matplotlib is not installed: skipped {png_path}")
        return None
    return png_path


def plot_training_curve(rows: list[dict[str, Any]], best_epoch: int, title: str, path: Path) -> None:
    """Training loss and validation accuracy per epoch (the rows of NAME.train-log.csv) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] for r in rows]
    fig, (ax_loss, ax_acc) = plt.subplots(1, 2, figsize=(8.0, 3.2))
    ax_loss.plot(epochs, [r["train_loss"] for r in rows], marker=".")
    ax_loss.set_xlabel("epoch")
    ax_loss.set_ylabel("training loss")
    ax_acc.plot(epochs, [r["val_accuracy"] for r in rows], marker=".", color="tab:green")
    ax_acc.axvline(best_epoch, color="grey", linestyle="--", linewidth=0.8, label=f"best (epoch {best_epoch})")
    ax_acc.set_xlabel("epoch")
    ax_acc.set_ylabel("val balanced accuracy")
    ax_acc.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), suffix=".png")
    plt.close(fig)


def plot_learning_curves(rows: list[dict[str, Any]], path: str | Path, *, title: str = "V-QF") -> Path:
    """Plot return, accuracy, views per target (train epsilon-greedy and val greedy) and loss.

    Args:
        rows: log rows as written by :func:`train_dqn`.
        path: PNG to write.
        title: figure title.

    Returns:
        The PNG path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = [r for r in rows if r["split"] == "train"]
    val = [r for r in rows if r["split"] == "val"]
    figure, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    panels = [("return", "mean return per episode"), ("accuracy", "accuracy at STOP"),
              ("views", "views per target")]
    for axis, (key, label) in zip(axes.flat, panels):
        axis.plot([r["step"] for r in train], [r[key] for r in train], label="train (epsilon-greedy)", lw=1)
        axis.plot([r["step"] for r in val], [r[key] for r in val], "o-", label="val (greedy)", ms=3)
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[0, 0].legend(loc="lower right", fontsize=8)
    loss_axis = axes[1, 1]
    loss_axis.plot([r["step"] for r in train], [r.get("loss", float("nan")) for r in train], color="C3", lw=1)
    loss_axis.set_ylabel("Huber TD loss", color="C3")
    loss_axis.grid(alpha=0.3)
    epsilon_axis = loss_axis.twinx()
    epsilon_axis.plot([r["step"] for r in train], [r.get("epsilon", float("nan")) for r in train], color="C2", lw=1)
    epsilon_axis.set_ylabel("epsilon", color="C2")
    for axis in axes[1]:
        axis.set_xlabel("environment steps")
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    path = Path(path)
    atomic_write(path, lambda tmp: figure.savefig(tmp, dpi=110, format="png"), suffix=".png")
    plt.close(figure)
    return path


def plot_confusions(result: dict[str, Any], png_path: str | Path) -> None:
    """One row-normalised confusion matrix per evaluated view count, in one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = result["class_names"]
    counts = list(result["metrics"])
    columns = min(3, len(counts))
    rows = math.ceil(len(counts) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 3.3 * rows), squeeze=False)
    for ax in axes.flat[len(counts):]:
        ax.axis("off")
    for ax, n in zip(axes.flat, counts):
        confusion = np.array(result["metrics"][n]["confusion"], dtype=np.float64)
        normalised = confusion / np.maximum(confusion.sum(axis=1, keepdims=True), 1)
        ax.imshow(normalised, vmin=0, vmax=1, cmap="Blues")
        for i in range(len(names)):
            for j in range(len(names)):
                ax.text(j, i, f"{normalised[i, j]:.2f}", ha="center", va="center", fontsize=6,
                        color="white" if normalised[i, j] > 0.5 else "black")
        ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=7)
        ax.set_yticks(range(len(names)), names, fontsize=7)
        ax.set_title(f"{n} view(s): acc {result['metrics'][n]['accuracy']:.3f}", fontsize=8)
        ax.set_xlabel("predicted", fontsize=7)
        ax.set_ylabel("true", fontsize=7)
    fig.suptitle(f"{result['model_kind']} on {result['split']} split", fontsize=9)
    fig.tight_layout()
    atomic_write(png_path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), suffix=".png")
    plt.close(fig)
