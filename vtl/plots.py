"""Figures: material contact sheets and tactile sequences, as PNG files.

Matplotlib with the non-interactive Agg backend, so they render headless.
"""

from __future__ import annotations

import math
import pathlib
import textwrap
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vtl import metrics  # noqa: E402

def _save(fig, path: str | pathlib.Path, dpi: int) -> pathlib.Path:
  """Lays out, writes and closes a figure; returns its path."""
  fig.tight_layout()
  path = pathlib.Path(path)
  fig.savefig(path, dpi=dpi)
  plt.close(fig)
  return path


AXIS_TITLES = ("x-axis shear force", "y-axis shear force",
               "z-axis pressing force")


def contact_sheet(images: Sequence[np.ndarray], labels: Sequence[str],
                  path: str | pathlib.Path, columns: int = 5,
                  title: str = "") -> pathlib.Path:
  """A grid of images (RGB uint8, or grey floats in [-1, 1]) with a label each."""
  rows = math.ceil(len(images) / columns)
  fig, axes = plt.subplots(rows, columns, figsize=(2.3 * columns, 2.5 * rows),
                           squeeze=False)
  for ax in axes.ravel():
    ax.axis("off")
  for ax, image, label in zip(axes.ravel(), images, labels):
    if image.ndim == 2:
      ax.imshow(image, cmap="gray", vmin=-1, vmax=1)
    else:
      ax.imshow(image)
    ax.set_title(label, fontsize=9)
  if title:
    fig.suptitle(title)
  return _save(fig, path, dpi=100)


def plot_tactile(sequences: Sequence[np.ndarray], path: str | pathlib.Path,
                 labels: Sequence[str] = ("",), title: str = "",
                 ylim: tuple[float, float] | None = (-1, 1),
                 ylabel: str = "normalised value") -> pathlib.Path:
  """Tactile sequences as the paper's figure: x, y, z panels, one curve per taxel.

  Args:
    sequences: one or more (T, taxels, 3) arrays, e.g. true and reconstructed;
      each gets a column of panels.
    path: PNG file to write.
    labels: a column title per sequence.
    title: figure title.
    ylim: y range of every panel (normalised data spans [-1, 1]), or None
      for one range per axis shared by all columns.
    ylabel: the y axis' label.
  """
  fig, axes = plt.subplots(3, len(sequences), figsize=(4.5 * len(sequences), 7),
                           squeeze=False, sharex=True, sharey="row")
  for col, (sequence, label) in enumerate(zip(sequences, labels)):
    sequence = np.asarray(sequence)
    for axis in range(3):
      ax = axes[axis, col]
      ax.plot(sequence[:, :, axis], linewidth=0.9, alpha=0.85)
      ax.set_title(f"{label}: {AXIS_TITLES[axis]}" if label
                   else AXIS_TITLES[axis], fontsize=10)
      if ylim is not None:
        ax.set_ylim(*ylim)
      ax.grid(alpha=0.3)
    axes[-1, col].set_xlabel("time step")
  for axis in range(3):
    axes[axis, 0].set_ylabel(ylabel)
  if title:
    fig.suptitle(title)
  return _save(fig, path, dpi=90)


KNOWN_COLOR, UNKNOWN_COLOR = "tab:red", "tab:blue"


def _known_legend(ax) -> None:
  from matplotlib.lines import Line2D  # noqa: PLC0415
  ax.legend(handles=[
      Line2D([], [], marker="o", linestyle="", markerfacecolor="white",
             markeredgecolor=KNOWN_COLOR, markeredgewidth=2, label="known"),
      Line2D([], [], marker="o", linestyle="", markerfacecolor="white",
             markeredgecolor=UNKNOWN_COLOR, markeredgewidth=2,
             label="unknown")], loc="best", fontsize=8)


def latent_scatter(latents: np.ndarray, units: tuple[int, int],
                   values: np.ndarray, known: np.ndarray,
                   material_ids: Sequence[int], path: str | pathlib.Path,
                   property_label: str, title: str = "") -> pathlib.Path:
  """The paper's Fig. 7: materials in the plane of two latent units.

  Args:
    latents: (M, U) material latents.
    units: the two units on the x and y axes.
    values: (M,) property shading the circles.
    known: (M,) bool; known materials are ringed in red, unknown in blue.
    material_ids: the number written on each circle.
  """
  latents, values = np.asarray(latents), np.asarray(values)
  known = np.asarray(known, bool)
  fig, ax = plt.subplots(figsize=(6.4, 5.2))
  points = ax.scatter(latents[:, units[0]], latents[:, units[1]], c=values,
                      cmap="viridis", s=260,
                      edgecolors=np.where(known, KNOWN_COLOR, UNKNOWN_COLOR),
                      linewidths=2)
  for (x, y), number in zip(latents[:, list(units)], material_ids):
    ax.annotate(str(number), (x, y), ha="center", va="center", fontsize=7,
                color="white", fontweight="bold")
  fig.colorbar(points, ax=ax, label=textwrap.fill(property_label, 45))
  ax.set_xlabel(f"latent unit z{units[0] + 1}")
  ax.set_ylabel(f"latent unit z{units[1] + 1}")
  ax.grid(alpha=0.3)
  _known_legend(ax)
  ax.set_title(textwrap.fill(title, 70), fontsize=9)
  return _save(fig, path, dpi=100)


def latent_pairs(latents: np.ndarray, known: np.ndarray,
                 material_ids: Sequence[int], path: str | pathlib.Path,
                 title: str = "") -> pathlib.Path:
  """Every pair of latent units as a scatter (lower triangle), each unit's
  values as a strip on the diagonal; known red, unknown blue."""
  latents = np.asarray(latents)
  known = np.asarray(known, bool)
  units = latents.shape[1]
  colors = np.where(known, KNOWN_COLOR, UNKNOWN_COLOR)
  fig, axes = plt.subplots(units, units, figsize=(2.4 * units, 2.4 * units),
                           squeeze=False)
  for i in range(units):
    for j in range(units):
      ax = axes[i, j]
      if j > i:
        ax.axis("off")
        continue
      if i == j:
        ax.scatter(latents[:, i], np.zeros(len(latents)), c=colors, s=20)
        ax.set_yticks([])
      else:
        ax.scatter(latents[:, j], latents[:, i], c=colors, s=25)
        for (x, y), number in zip(latents[:, [j, i]], material_ids):
          ax.annotate(str(number), (x, y), fontsize=6, xytext=(2, 2),
                      textcoords="offset points")
      if i == units - 1:
        ax.set_xlabel(f"z{j + 1}")
      if j == 0 and i > 0:
        ax.set_ylabel(f"z{i + 1}")
      ax.tick_params(labelsize=7)
  _known_legend(axes[0, 0])
  if title:
      fig.suptitle(textwrap.fill(title, 90), fontsize=10)
  return _save(fig, path, dpi=90)


def training_curves(records: Sequence[dict], path: str | pathlib.Path,
                    keys: Sequence[str] = ("train_loss", "validation_loss",
                                           "unknown_loss"),
                    title: str = "") -> pathlib.Path:
  """One panel per key of the metrics.jsonl records, a line per member."""
  members = sorted({r["member"] for r in records})
  fig, axes = plt.subplots(1, len(keys), figsize=(4.6 * len(keys), 3.8),
                           squeeze=False, sharey=True)
  for ax, key in zip(axes[0], keys):
    for member in members:
      rows = sorted((r for r in records if r["member"] == member and key in r),
                    key=lambda r: r["epoch"])
      if rows:
        label = f"member {member} (seed {rows[0]['seed']}, {rows[0]['split']})"
        ax.plot([r["epoch"] for r in rows], [r[key] for r in rows],
                marker="o", markersize=3, label=label)
    ax.set_title(key.replace("_", " "), fontsize=10)
    ax.set_xlabel("epoch")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.grid(alpha=0.3)
  axes[0, 0].set_ylabel("loss")
  axes[0, 0].legend(fontsize=7)
  if title:
    fig.suptitle(title)
  return _save(fig, path, dpi=90)


def metric_distributions(values: dict[str, dict[str, Sequence[float]]],
                         path: str | pathlib.Path,
                         targets: dict[str, float] | None = None,
                         limits: dict[str, tuple[float, float]] | None = None,
                         columns: int = 3, title: str = "") -> pathlib.Path:
  """Per metric a panel: each model's per-member values as points, their mean
  with a 95% interval as an error bar, and an optional target line.

  Args:
    values: {metric title: {model name: per-member values}}.
    targets: {metric title: goal value}, drawn dashed.
    limits: {metric title: (low, high)} y range; points beyond it are drawn
      on its edge as triangles pointing out.
  """
  names = list(values)
  rows = math.ceil(len(names) / columns)
  fig, axes = plt.subplots(rows, min(columns, len(names)),
                           figsize=(3.6 * min(columns, len(names)), 3.9 * rows),
                           squeeze=False)
  for ax in axes.ravel()[len(names):]:
    ax.axis("off")
  for ax, name in zip(axes.ravel(), names):
    models = list(values[name])
    low, high = (limits or {}).get(name, (-np.inf, np.inf))
    for x, model in enumerate(models):
      points = np.asarray(values[name][model], float)
      jitter = np.linspace(-0.15, 0.15, len(points)) if len(points) > 1 else np.zeros(1)
      inside = (points >= low) & (points <= high)
      ax.scatter(x + jitter[inside], points[inside], s=14, alpha=0.6,
                 color="grey")
      ax.scatter(x + jitter[points < low], np.full((points < low).sum(), low),
                 marker="v", s=18, color="grey")
      ax.scatter(x + jitter[points > high], np.full((points > high).sum(), high),
                 marker="^", s=18, color="grey")
      i = metrics.interval(points)
      ax.errorbar(x, i.mean, yerr=[[i.mean - i.low], [i.high - i.mean]],
                  fmt="D", color="black", capsize=4)
    if targets and name in targets:
      ax.axhline(targets[name], linestyle="--", color="tab:green",
                 label=f"goal {targets[name]:g}")
      ax.legend(fontsize=7, loc="lower right")
    if np.isfinite(low) and np.isfinite(high):
      ax.set_ylim(low - 0.03 * (high - low), high + 0.03 * (high - low))
    ax.set_xticks(range(len(models)))
    ax.set_xticklabels(models, rotation=25, ha="right", fontsize=8)
    ax.set_title(name, fontsize=10)
    ax.grid(alpha=0.3, axis="y")
  if title:
    fig.suptitle(title, fontsize=10)
  return _save(fig, path, dpi=90)
