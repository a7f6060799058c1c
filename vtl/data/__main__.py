"""``python -m vtl.data``: build, load and look at datasets.

    python -m vtl.data build synthetic_vt [--data_dir DIR] [--overwrite]
    python -m vtl.data build pfn_vt --manual_dir DIR_WITH_THE_ZIP
    python -m vtl.data build vt_folder --manual_dir MY_FOLDER
    python -m vtl.data load synthetic_vt         # sizes and timings
    python -m vtl.data show synthetic_vt --out DIR   # contact sheet, a recording
    python -m vtl.data show synthetic_vt/small --split random --num_known 4 ...

(TFDS's own ``tfds build`` needs TensorFlow; this does not.) The default data
directory is ``$VTL_DATA_DIR``, else ``~/tensorflow_datasets``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
from collections.abc import Sequence

import numpy as np

from vtl import defaults
from vtl import preprocess
from vtl.data import loading


def _config(args) -> dict:
  config = defaults.data_config().to_dict()
  config.update(name=args.name, data_dir=args.data_dir or "",
                manual_dir=args.manual_dir or "")
  config["split"].update(kind=args.split, num_known=args.num_known)
  return config


def _build(args) -> None:
  start = time.perf_counter()
  dataset = loading.build(_config(args), overwrite=args.overwrite)
  print(f"{dataset.name} {dataset.version}: {dataset.info.splits.total_num_examples}"
        f" trials in {dataset.data_dir} ({time.perf_counter() - start:.1f} s)")


def _load(args) -> loading.VisuoTactileData:
  start = time.perf_counter()
  data = loading.load(_config(args))
  seconds = time.perf_counter() - start
  print(f"{data.info['dataset']}: {data.num_trials} trials of "
        f"{len(data.material_ids)} materials, loaded in {seconds:.1f} s")
  for name in ("edges", "tactile", "noise"):
    array = getattr(data, name)
    print(f"  {name:8s} {str(array.shape):24s} {array.dtype}  "
          f"{array.nbytes / 2**20:7.1f} MiB")
  print(f"  in memory: {data.nbytes / 2**20:.1f} MiB")
  return data


def _show(args) -> None:
  from vtl import plots  # matplotlib only here
  data = _load(args)
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  first = loading.material_images(_config(args))
  ids = list(first)
  names = dict(zip(data.material_ids.tolist(), data.material_names))
  sheet = plots.contact_sheet([first[m] for m in ids],
                              [f"({m}) {names[m]}" for m in ids],
                              out / "contact_sheet.png",
                              title=f"{data.info['dataset']}: trial 0 of each "
                              "material")
  edges = [preprocess.decode_edges(data.edges[np.flatnonzero(
      data.material == list(data.material_ids).index(m))[0], 0, :, :, 0])
      for m in ids]
  edge_sheet = plots.contact_sheet(edges, [f"({m}) edges" for m in ids],
                                   out / "edge_crops.png",
                                   title="first edge crop of trial 0"
                                   + (", channel 1" if data.edges.shape[-1] > 1
                                      else ""))
  material = args.material if args.material is not None else int(ids[0])
  index = np.flatnonzero(data.material_ids[data.material] == material)
  if not len(index):
    raise SystemExit(f"no material {material}; materials are {ids}")
  sequence = preprocess.normalize_tactile(data.tactile[index[0]],
                                          data.splits[0].scale)
  curve = plots.plot_tactile([sequence], out / f"tactile_{material}.png",
                             title=f"({material}) {names[material]}, trial 0 "
                             "(normalised)")
  for path in (sheet, edge_sheet, curve):
    print(f"wrote {path}")


def main(argv: Sequence[str] | None = None) -> None:
  parser = argparse.ArgumentParser(prog="python -m vtl.data",
                                   description=__doc__.split("\n\n")[0])
  commands = parser.add_subparsers(dest="command", required=True)
  for name, helptext in (("build", "build a dataset's files"),
                         ("load", "load a dataset, print sizes and timings"),
                         ("show", "write a contact sheet and a recording plot")):
    command = commands.add_parser(name, help=helptext)
    command.add_argument("name", help="synthetic_vt[/small], pfn_vt or vt_folder")
    command.add_argument("--data_dir", help="where builds are cached")
    command.add_argument("--manual_dir",
                         help="pfn_vt: folder with the zip; vt_folder: the folder")
    command.add_argument("--overwrite", action="store_true",
                         help="rebuild even if built")
    command.add_argument("--split", choices=("paper", "random"),
                         default="paper",
                         help="held-out materials; paper needs materials 1-25")
    command.add_argument("--num_known", type=int, default=15,
                         help="known materials of a random split")
    if name == "show":
      command.add_argument("--out", required=True, help="folder for the PNGs")
      command.add_argument("--material", type=int,
                           help="material whose recording to plot")
  args = parser.parse_args(argv)
  try:
    {"build": _build, "load": _load, "show": _show}[args.command](args)
  except (FileNotFoundError, ValueError) as e:
    print(f"error: {e}", file=sys.stderr)
    raise SystemExit(1) from None


if __name__ == "__main__":
  main()
