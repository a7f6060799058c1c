"""Figures: material contact sheets, tactile sequences, latent spaces and
predictions, as PNG files.

Matplotlib with the non-interactive Agg backend, so they render headless.
Every function takes the PNG's path; given None instead it returns the open
figure (for a notebook to show).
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

from vtl import defaults  # noqa: E402
from vtl import metrics  # noqa: E402

def _save(fig, path: str | pathlib.Path | None, dpi: int):
  """Lays out, writes and closes a figure; returns its path. With no path
  (a notebook), returns the figure itself, open."""
  fig.tight_layout()
  if path is None:
    return fig
  path = pathlib.Path(path)
  fig.savefig(path, dpi=dpi)
  plt.close(fig)
  return path


AXIS_TITLES = ("x-axis shear force", "y-axis shear force",
               "z-axis pressing force")


def contact_sheet(images: Sequence[np.ndarray], labels: Sequence[str],
                  path: str | pathlib.Path | None, columns: int = 5,
                  title: str = ""):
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


def _channel_titles(channels: int) -> tuple[str, ...]:
  """Panel titles of a decoded target's channels (`defaults.TARGET_CHANNELS`)."""
  if channels == len(AXIS_TITLES):
    return AXIS_TITLES
  for names in defaults.TARGET_CHANNELS.values():
    if len(names) == channels:
      return names
  return tuple(f"channel {c}" for c in range(channels))


def plot_tactile(sequences: Sequence[np.ndarray],
                 path: str | pathlib.Path | None,
                 labels: Sequence[str] = ("",), title: str = "",
                 ylim: tuple[float, float] | None = (-1, 1),
                 ylabel: str = "normalised value"):
  """Tactile sequences as the paper's figure: x, y, z panels, one curve per taxel
  (a panel per channel of a target with more, e.g. the envelope's 6).

  Args:
    sequences: one or more (T, taxels, channels) arrays, e.g. true and
      reconstructed; each gets a column of panels.
    path: PNG file to write.
    labels: a column title per sequence.
    title: figure title.
    ylim: y range of every panel (normalised data spans [-1, 1]), or None
      for one range per channel shared by all columns.
    ylabel: the y axis' label.
  """
  channels = np.shape(sequences[0])[-1]
  titles = _channel_titles(channels)
  fig, axes = plt.subplots(channels, len(sequences),
                           figsize=(4.5 * len(sequences), 2.3 * channels),
                           squeeze=False, sharex=True, sharey="row")
  for col, (sequence, label) in enumerate(zip(sequences, labels)):
    sequence = np.asarray(sequence)
    for axis in range(channels):
      ax = axes[axis, col]
      ax.plot(sequence[:, :, axis], linewidth=0.9, alpha=0.85)
      ax.set_title(f"{label}: {titles[axis]}" if label else titles[axis],
                   fontsize=10)
      if ylim is not None:
        ax.set_ylim(*ylim)
      ax.grid(alpha=0.3)
    axes[-1, col].set_xlabel("time step")
  for axis in range(channels):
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
                   material_ids: Sequence[int], path: str | pathlib.Path | None,
                   property_label: str, title: str = ""):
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
                 material_ids: Sequence[int], path: str | pathlib.Path | None,
                 title: str = ""):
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


def training_curves(records: Sequence[dict], path: str | pathlib.Path | None,
                    keys: Sequence[str] = ("train_loss", "validation_loss",
                                           "unknown_loss"),
                    title: str = ""):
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
                         path: str | pathlib.Path | None,
                         targets: dict[str, float] | None = None,
                         limits: dict[str, tuple[float, float]] | None = None,
                         columns: int = 3, title: str = ""):
  """Per metric a panel: each model's per-member values as points, their mean
  with a 95% interval as an error bar, and an optional target line.

  Args:
    values: {metric title: {model name: per-member values}}.
    targets: {metric title: a reference level (e.g. chance's 95th
      percentile)}, drawn dashed.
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
                 label=f"chance 95%: {targets[name]:.2f}")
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


def prediction(image: np.ndarray, edges: np.ndarray, estimate,
               known_values: np.ndarray, path: str | pathlib.Path | None):
  """One image's `vtl.predict.Estimate`: the image, its edge map ((H, W) or
  (H, W, C), the first channel shown), every
  property's estimate with the members' spread against the known materials'
  range, and the predicted tactile sequence (mean over the members)."""
  names = list(estimate.properties)
  # The headline properties when the reference has them (its others are in
  # the estimate's JSON), else all.
  shown = [n for n in ("roughness", "hardness", "friction") if n in names] or names
  fig = plt.figure(figsize=(13.5, 8.2))
  grid = fig.add_gridspec(2, 3, height_ratios=(1.1, 1))
  ax = fig.add_subplot(grid[0, 0])
  ax.imshow(image, cmap=None if np.ndim(image) == 3 else "gray")
  ax.set_title(textwrap.fill(f"{estimate.source}", 40), fontsize=9)
  ax.axis("off")
  ax = fig.add_subplot(grid[0, 1])
  edges = np.asarray(edges)
  ax.imshow(edges[..., 0] if edges.ndim == 3 else edges, cmap="gray",
            vmin=-1, vmax=1)
  ax.set_title("edge map (network input before cropping"
               + (f"; channel 1 of {edges.shape[-1]})"
                  if edges.ndim == 3 and edges.shape[-1] > 1 else ")"),
               fontsize=9)
  ax.axis("off")
  bars = grid[0, 2].subgridspec(len(shown), 1, hspace=1.6)
  for row, name in enumerate(shown):
    p, j = estimate.properties[name], names.index(name)
    ax = fig.add_subplot(bars[row])
    low, high = np.min(known_values[:, j]), np.max(known_values[:, j])
    ax.axvspan(low, high, color="0.85", label="known materials' range")
    ax.plot(p.per_member, np.zeros(len(p.per_member)), "|", color="tab:gray",
            markersize=12, label="members")
    ax.errorbar([p.mean], [0], xerr=[p.std], fmt="o", color="tab:blue",
                capsize=4, label="mean +- std")
    pad = 0.1 * max(high - low, abs(p.mean) * 0.1, 1e-6)
    ax.set_xlim(min(low, p.mean - p.std) - pad, max(high, p.mean + p.std) + pad)
    ax.set_yticks([])
    ax.set_title(f"{name}: {p.mean:.3g} +- {p.std:.2g}", fontsize=9)
    ax.set_xlabel(p.unit.split(" (")[0], fontsize=7)
    ax.tick_params(labelsize=7)
    if row == 0:
      ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.35),
                ncol=3, frameon=False)
  if estimate.tactile is not None:
    mean = np.asarray(estimate.tactile).mean(axis=0)
    titles = _channel_titles(mean.shape[-1])
    for axis in range(3):  # the 3 axes, or the envelope's levels
      ax = fig.add_subplot(grid[1, axis])
      ax.plot(mean[:, :, axis], linewidth=0.9, alpha=0.85)
      ax.set_title(f"predicted {titles[axis]}", fontsize=9)
      ax.set_xlabel("time step")
      ax.set_ylabel("sensor counts (mean over members)", fontsize=8)
      ax.grid(alpha=0.3)
  else:
    ax = fig.add_subplot(grid[1, :])
    ax.axis("off")
    ax.text(0.5, 0.5, "tactile sequence not decoded", ha="center")
  nearest = ", ".join(f"{n.material_id} {n.name}" for n in estimate.nearest)
  fig.suptitle(textwrap.fill(f"nearest known materials: {nearest}", 110),
               fontsize=10)
  return _save(fig, path, dpi=90)


def material_world(worlds: dict[str, dict[str, np.ndarray]],
                   path: str | pathlib.Path | None, title: str = ""):
  """How materials' looks follow their feel, world by world.

  Args:
    worlds: name -> arrays over its materials: ``gloss``, ``friction_static``,
      ``fibres``, ``stiffness`` (N/mm), ``period`` (mm), ``amplitude`` (mm).
      The first world is drawn on top, in black.
  """
  panels = (("friction_static", "gloss", False, False),
            ("stiffness", "fibres", True, False),
            ("period", "amplitude", False, True))
  fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8))
  names = list(worlds)
  for ax, (x, y, log_x, log_y) in zip(axes, panels):
    for name in names[::-1]:
      first = name == names[0]
      values = worlds[name]
      rho = metrics.spearman(np.log(values[x]) if log_x else values[x],
                             np.log(values[y]) if log_y else values[y])
      ax.scatter(values[x], values[y], s=22 if first else 6,
                 c="k" if first else None, alpha=1.0 if first else 0.35,
                 label=f"{name} (n={len(values[x])}, rho {rho:+.2f})",
                 zorder=3 if first else 2)
    ax.set_xscale("log" if log_x else "linear")
    ax.set_yscale("log" if log_y else "linear")
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.legend(fontsize=7)
  if title:
    fig.suptitle(title)
  return _save(fig, path, dpi=100)


def learning_curve(curve: dict, path: str | pathlib.Path | None):
  """A `vtl.curves.learning_curve`: validation MSE per epoch against its
  plateau and the per-material-mean floor, and the unknown probe rho of
  each property at the kept checkpoints against its chance p95."""
  fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
  steps = np.asarray(curve["epochs"]) * curve["steps_per_epoch"]
  for row in curve["validation_mse_per_member"]:
    left.plot(steps, row, color="0.7", lw=0.8)
  left.plot(steps, curve["validation_mse"], color="k", label="member mean")
  plateau = curve["plateau"]
  left.axhline(plateau["best"] * 1.05, color="tab:blue", ls=":",
               label=f"plateau +5% ({plateau['steps_within']} steps)")
  left.axhline(curve["material_mean_floor"], color="tab:red", ls="--",
               label=f"per-material mean {curve['material_mean_floor']:.4f}")
  left.set_xlabel("optimiser steps per member")
  left.set_ylabel("validation MSE")
  left.legend(fontsize=7)
  left.grid(alpha=0.3)
  points = curve["checkpoints"]
  if points:
    at = [c["steps"] for c in points]
    for k, name in enumerate(points[0]["probe_rho"]):
      color = f"C{k}"
      right.plot(at, [c["probe_rho"][name] for c in points], marker="o",
                 color=color, label=name)
      right.plot(at, [c["probe_rho_p95"][name] for c in points], ls=":",
                 color=color)
  right.axhline(0, color="0.5", lw=0.8)
  right.set_xlabel("optimiser steps per member")
  right.set_ylabel("unknown probe rho (dotted: chance p95)")
  right.legend(fontsize=7)
  right.grid(alpha=0.3)
  return _save(fig, path, dpi=90)


def study(rows: Sequence[dict], x_field: str, path: str | pathlib.Path | None,
          title: str = ""):
  """A sweep's scores against one swept field (`vtl.sweep.member_scores`
  rows): a panel per held-out part (row) and property (column), a line per
  model with its 95% interval over the members, and the proposed model's
  chance p95 dotted."""
  parts = list(dict.fromkeys(r["part"] for r in rows))
  props = list(dict.fromkeys(r["property"] for r in rows))
  models = list(dict.fromkeys(r["model"] for r in rows))
  fig, axes = plt.subplots(len(parts), len(props), squeeze=False,
                           figsize=(4.2 * len(props), 3.4 * len(parts)),
                           sharey=True)
  for i, part in enumerate(parts):
    for j, prop in enumerate(props):
      ax = axes[i, j]
      for k, model in enumerate(models):
        mine = sorted((r for r in rows if (r["part"], r["property"],
                                           r["model"]) == (part, prop, model)),
                      key=lambda r: r["values"][x_field])
        if not mine:
          continue
        x = [r["values"][x_field] for r in mine]
        mean = np.array([r["mean"] for r in mine])
        low = np.array([r["ci95"][0] for r in mine])
        high = np.array([r["ci95"][1] for r in mine])
        ax.errorbar(x, mean, yerr=[mean - low, high - mean], marker="o",
                    capsize=3, color=f"C{k}", label=model)
        if model == "proposed":
          ax.plot(x, [r["chance_p95"] for r in mine], ls=":", color="0.4",
                  label="chance p95 (proposed)")
      ax.axhline(0, color="0.6", lw=0.8)
      ax.set_title(f"{prop}, {part.replace('_', ' ')}", fontsize=9)
      ax.set_xlabel(x_field.split(".")[-1])
      ax.set_xscale("log", base=2)
      ax.grid(alpha=0.3)
  axes[0, 0].set_ylabel("probe rho, member mean and 95% interval")
  axes[0, -1].legend(fontsize=7)
  if title:
    fig.suptitle(title)
  return _save(fig, path, dpi=90)


def parameter_effect(effect: dict, images: Sequence[np.ndarray],
                     crops: Sequence[np.ndarray], labels: Sequence[str],
                     path: str | pathlib.Path | None, title: str = ""):
  """What one material parameter changes in the network's input.

  Args:
    effect: ``features`` (F names), ``effect`` (M, F) each material's
      change of each texture feature between the two values, and
      ``between`` (F,) the materials' own spread of it, both in trial
      standard deviations.
    images, crops, labels: one material's camera image and first input
      crop (2-D, in [-1, 1]) at each value, and the values' labels.
  """
  fig = plt.figure(figsize=(11, 7.2))
  grid = fig.add_gridspec(2, 2 * len(images), height_ratios=(1, 1.25))
  for i, (image, crop, label) in enumerate(zip(images, crops, labels)):
    for j, (shown, what) in enumerate(((image, "camera"), (crop, "input"))):
      ax = fig.add_subplot(grid[0, 2 * j + i])
      ax.imshow(shown, **({} if shown.ndim == 3 else
                          dict(cmap="gray", vmin=-1, vmax=1)))
      ax.set_title(f"{what}, {label}", fontsize=9)
      ax.axis("off")
  ax = fig.add_subplot(grid[1, :])
  names = list(effect["features"])
  values = np.asarray(effect["effect"], np.float64)
  positions = np.arange(len(names))
  ax.boxplot(values, positions=positions, widths=0.5, showfliers=False)
  ax.scatter(positions, effect["between"], marker="x", c="C3", zorder=3,
             label="spread between materials")
  ax.axhline(0, c="k", lw=0.6)
  for level in (-1, 1):
    ax.axhline(level, c="k", lw=0.6, ls=":")
  ax.set_xticks(positions, names, rotation=45, ha="right", fontsize=8)
  ax.set_ylabel("change, in trial standard deviations")
  ax.legend(fontsize=8, loc="upper left")
  if title:
    fig.suptitle(title, fontsize=10)
  return _save(fig, path, dpi=90)
