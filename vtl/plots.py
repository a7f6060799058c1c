"""Figures: material contact sheets and tactile sequences, as PNG files.

Matplotlib with the non-interactive Agg backend, so they render headless.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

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
  fig.tight_layout()
  path = pathlib.Path(path)
  fig.savefig(path, dpi=100)
  plt.close(fig)
  return path


def plot_tactile(sequences: Sequence[np.ndarray], path: str | pathlib.Path,
                 labels: Sequence[str] = ("",), title: str = "",
                 ylim: tuple[float, float] | None = (-1, 1)) -> pathlib.Path:
  """Tactile sequences as the paper's figure: x, y, z panels, one curve per taxel.

  Args:
    sequences: one or more (T, taxels, 3) arrays, e.g. true and reconstructed;
      each gets a column of panels.
    path: PNG file to write.
    labels: a column title per sequence.
    title: figure title.
    ylim: y range of every panel (normalised data spans [-1, 1]), or None.
  """
  fig, axes = plt.subplots(3, len(sequences), figsize=(4.5 * len(sequences), 7),
                           squeeze=False, sharex=True)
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
    axes[axis, 0].set_ylabel("normalised value" if ylim == (-1, 1)
                             else "value")
  if title:
    fig.suptitle(title)
  fig.tight_layout()
  path = pathlib.Path(path)
  fig.savefig(path, dpi=90)
  plt.close(fig)
  return path
