"""Training throughput of the paper's network: vtl vs PyTorch.

    python -m vtl.bench                                  # every implementation
    python -m vtl.bench --impl vtl,torch --members 1,8 --json FILE
    python -m vtl.bench --main configs/default.py        # the main job's phases

Implementations (``--impl``), all training `VisuoTactileNet` (paper defaults:
200x200 input, Table I) with Adam and the MSE loss on batches of 15:

- ``vtl``: vtl's training epoch (`ensemble.Ensemble`) as `configs/paper.py`
  runs it: float32, members one at a time (``member_group=1``);
  ``vtl_bf16``: the same with bfloat16 operands;
- ``torch``: the same network in PyTorch (`vtl.torch_reference`; eager, CPU;
  the ``bench`` extra), the E models trained one after another.

For each implementation and ensemble size E, one fresh subprocess (so peak RSS
is that record's own) compiles and warms up, then times ``--repeats`` calls of
``--steps`` steps for every member. Throughput is aggregate samples per second
over the ensemble; the record holds its median, min and max. The GEMM bound is
the model's training FLOPs (3x the forward multiply-adds, x2) at the float32
matmul rate measured in the same run. Each record names the library versions
and CPU cores it ran with, and so does the table's last line. With ``--main``
the last record (``"impl": "main_job"``) holds the main job's wall time and
phases (data build/load, compile estimate, training, evaluations during
training, the latent-space evaluation and each of its baselines), from a cold
compile.

The records are written as one JSON record set (`record_set`: the git commit
of the code that ran and whether it had uncommitted changes, the command line,
date, host, CPU cores and library versions, then the records) to ``--json
FILE``, by default ``docs/benchmarks/<YYYY-MM-DD>-<hostname>.json`` under the
current directory (`default_json_path`; never over an earlier run's file).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import math
import os
import pathlib
import re
import resource
import shlex
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence

import numpy as np

from vtl import provenance

IMPLS = ("vtl", "vtl_bf16", "torch")
# The compute dtype of each JAX implementation.
JAX_DTYPES = {"vtl": "float32", "vtl_bf16": "bfloat16"}
# Members computed together, as configs/paper.py trains them (the fastest
# on CPU: vmapped over weights, XLA's convolutions become grouped ones).
MEMBER_GROUP = 1
BATCH_SIZE = 15
LEARNING_RATE = 1e-3
# The record set's layout (`record_set`); a change of its keys bumps it.
FORMAT_VERSION = 2
# Where record sets go without --json, relative to the current directory.
BENCHMARKS_DIR = pathlib.Path("docs", "benchmarks")


def paper_network():
  """The network every implementation trains: `VisuoTactileNet`, paper defaults."""
  from vtl import models
  return models.VisuoTactileNet()


def forward_macs(net=None) -> int:
  """Multiply-adds of one sample's forward pass through `net` (a
  `VisuoTactileNet`, the paper's by default)."""
  from vtl import layers, models
  net = net or paper_network()
  macs, shape, channels = 0, (net.image_size, net.image_size), net.image_channels
  for spec, out in zip(models.IMAGE_ENCODER, net.encoder_channels):
    shape = layers.conv_output_shape(shape, spec.kernel, spec.stride,
                                     spec.padding)
    macs += math.prod(shape) * math.prod(spec.kernel) * channels * out
    channels = out
  seed = net.num_taxels * models.DECODER_SEED_STEPS
  pooled = 1 if net.encoder_pooling == "mean" else math.prod(shape)
  macs += pooled * channels * net.latent_dim + net.latent_dim * seed
  if net.encoder_highlights:
    # The fixed highlight path: its blur, two (S, S) matrix products a
    # channel (`preprocess.highlight_statistics`), and 2 statistics a
    # channel into the latent layer.
    macs += (2 * net.image_size**3 + 2 * net.latent_dim) * net.image_channels
  shape, channels = (*net.taxel_layout, models.DECODER_SEED_STEPS), 1
  for spec, out in zip(models.TACTILE_DECODER,
                       (*net.decoder_channels, models.NUM_AXES)):
    # Every input element meets every kernel tap once.
    macs += math.prod(shape) * math.prod(spec.kernel) * channels * out
    shape = layers.conv_transpose_output_shape(shape, spec.kernel, spec.stride,
                                               spec.padding)
    channels = out
  return macs


def training_flops() -> float:
  """FLOPs of one training sample: forward, input and weight gradients."""
  return 3 * 2 * forward_macs()


def gemm_bound_fraction(samples_per_s: float, gemm_flops_per_s: float) -> float:
  """Achieved training FLOP rate as a fraction of the matmul rate."""
  return samples_per_s * training_flops() / gemm_flops_per_s


def _peak_rss_mb() -> float:
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _record(impl: str, members: int, steps: int, times: Sequence[float]) -> dict:
  rates = [members * steps * BATCH_SIZE / t for t in times]
  return {"impl": impl, "members": members,
          "samples_per_s": statistics.median(rates),
          "samples_per_s_min": min(rates), "samples_per_s_max": max(rates),
          "samples_per_s_per_member": statistics.median(rates) / members,
          "repeats": len(times), "steps": steps, "batch_size": BATCH_SIZE,
          "peak_rss_mb": _peak_rss_mb(), "cpus": provenance.usable_cpus(),
          "versions": provenance.library_versions(
              provenance.VERSIONED + (("torch",) if impl == "torch" else ()))}


def bench_jax(impl: str, members: int, steps: int, repeats: int,
              warmup: int = 1) -> dict:
  """Times vtl's vmapped, jitted training epoch on random data."""
  import jax
  import jax.numpy as jnp
  import optax

  from vtl import ensemble, models, preprocess

  model = paper_network().clone(compute_dtype=JAX_DTYPES[impl])
  size = model.image_size
  rng = np.random.default_rng(0)
  n = steps * BATCH_SIZE
  crops = 4
  trials = max(32, -(-n // crops))
  dataset = ensemble.Dataset(
      edges=jnp.asarray(rng.integers(
          0, 256, (trials, crops, size, size, model.image_channels),
          dtype=np.uint8)),
      tactile=jnp.asarray(rng.normal(size=(trials, model.sequence_length,
                                           model.num_taxels, models.NUM_AXES)),
                          jnp.float32),
      material=jnp.asarray(np.arange(trials) % 8, jnp.int32))
  keys = jax.random.split(jax.random.key(0), 2 * members)
  member = ensemble.Member(
      init_key=keys[:members], data_key=keys[members:],
      train=jnp.asarray(np.stack([rng.permutation(trials * crops)[:n]
                                  for _ in range(members)]), jnp.int32),
      scale=preprocess.TactileScale(jnp.zeros((members, 3)),
                                    jnp.ones((members, 3))),
      classes=jnp.zeros((members, 8), jnp.int32),
      targets=jnp.zeros((members, 8, 1), jnp.float32))
  runner = ensemble.Ensemble(model, optax.adam(LEARNING_RATE), BATCH_SIZE,
                             eval_chunk=BATCH_SIZE, member_group=MEMBER_GROUP)
  state = runner.init(member)
  times = []
  for i in range(warmup + repeats):
    tick = time.perf_counter()
    state, loss = runner.epoch(state, dataset, member)
    jax.block_until_ready(loss)
    if i >= warmup:
      times.append(time.perf_counter() - tick)
  if not np.all(np.isfinite(np.asarray(loss))):
    raise RuntimeError(f"{impl}: non-finite loss in the benchmark")
  return _record(impl, members, steps, times)


def gemm_rate(size: int = 2048, repeats: int = 5) -> float:
  """XLA's float32 matmul rate on this machine, FLOP/s (median)."""
  import jax
  import jax.numpy as jnp
  a = jax.random.normal(jax.random.key(0), (size, size), jnp.float32)
  b = jax.random.normal(jax.random.key(1), (size, size), jnp.float32)
  matmul = jax.jit(jnp.matmul)
  matmul(a, b).block_until_ready()
  times = []
  for _ in range(repeats):
    tick = time.perf_counter()
    matmul(a, b).block_until_ready()
    times.append(time.perf_counter() - tick)
  return 2 * size**3 / statistics.median(times)


def _worker(args) -> None:
  if args.worker != "torch":  # JAX's workers run as every entry point does
    from vtl import runtime  # noqa: PLC0415  the torch worker imports no JAX
    runtime.apply_xla_flags()
  if args.worker == "gemm":
    record = {"gemm_flops_per_s": gemm_rate()}
  elif args.worker == "torch":
    # PyTorch is optional: only this worker imports it.
    from vtl import torch_reference
    times = torch_reference.time_training(
        paper_network(), args.worker_members, args.steps, args.repeats,
        BATCH_SIZE, LEARNING_RATE)
    record = _record("torch", args.worker_members, args.steps, times)
    record["torch_threads"] = torch_reference.threads()
  else:
    record = bench_jax(args.worker, args.worker_members, args.steps,
                       args.repeats)
  print("RECORD " + json.dumps(record), flush=True)


def _run_worker(argv: Sequence[str]) -> dict:
  result = subprocess.run([sys.executable, "-m", "vtl.bench", *argv],
                          capture_output=True, text=True, check=False)
  for line in result.stdout.splitlines():
    if line.startswith("RECORD "):
      return json.loads(line[len("RECORD "):])
  raise RuntimeError(f"benchmark worker {' '.join(argv)} failed:\n"
                     f"{result.stderr[-3000:]}")


def main_job_phases(config: str) -> dict:
  """Runs ``python -m vtl.main --config CONFIG`` in a fresh workdir, with a
  cold compilation cache, and returns `phases` of its timings."""
  from vtl import rundir  # noqa: PLC0415  JAX and orbax only when needed
  with tempfile.TemporaryDirectory() as workdir:
    env = {**os.environ, "VTL_COMPILATION_CACHE": ""}  # a cold compile
    tick = time.perf_counter()
    subprocess.run([sys.executable, "-m", "vtl.main", "--config", config,
                    "--workdir", workdir], check=True, env=env)
    wall = time.perf_counter() - tick
    run_dir = rundir.RunDir(workdir)
    timings = run_dir.read_timings()
    latent = run_dir.read_evaluation_timings()
  return {"config": config, **phases(timings, latent, wall)}


def phases(timings: dict, evaluation_timings: dict, wall_s: float) -> dict:
  """The main job's phases from its timings.json and evaluation_timings.json.

  The first epoch's excess over the median of the others estimates the
  compile time; ``other_s`` is the wall time no phase accounts for: process
  start and imports, initialising the ensemble (its compile included),
  checkpoints and TensorBoard, writing the run.
  """
  epochs = timings["epochs_s"]
  steady = statistics.median(epochs[1:]) if len(epochs) > 1 else None
  out = {"wall_s": wall_s, "data_s": timings["data_s"],
         "compile_s_estimate": None if steady is None else epochs[0] - steady,
         "training_s": sum(epochs), "epoch_s_median": steady,
         "evaluation_s": (sum(timings["evaluations_s"])
                          + timings["final_evaluation_s"]),
         "latent_evaluation_s": timings.get("latent_evaluation_s", 0.0),
         "epochs": len(epochs)}
  # Each baseline of the latent-space evaluation (classification_s, ...).
  out.update({f"latent_{k}": v for k, v in evaluation_timings.items()
              if k != "total_s"})
  out["other_s"] = wall_s - (out["data_s"] + out["training_s"]
                             + out["evaluation_s"] + out["latent_evaluation_s"])
  return out


def format_table(records: Sequence[dict], gemm: float) -> str:
  """The records as a text table with ratios vs PyTorch and the GEMM bound."""
  torch_rate = {r["members"]: r["samples_per_s"] for r in records
                if r["impl"] == "torch"}
  bound = gemm / training_flops()  # samples/s
  header = ("impl", "E", "samples/s", "min-max", "per model", "vs torch",
            "of GEMM bound", "peak RSS MB")
  rows = []
  for r in records:
    ratio = (f"{r['samples_per_s'] / torch_rate[r['members']]:.2f}x"
             if r["members"] in torch_rate else "-")
    rows.append((r["impl"], str(r["members"]), f"{r['samples_per_s']:.1f}",
                 f"{r['samples_per_s_min']:.1f}-{r['samples_per_s_max']:.1f}",
                 f"{r['samples_per_s_per_member']:.1f}", ratio,
                 f"{gemm_bound_fraction(r['samples_per_s'], gemm):.0%}",
                 f"{r['peak_rss_mb']:.0f}"))
  widths = [max(len(c) for c in col) for col in zip(header, *rows)]
  line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths))  # noqa: E731
  lines = [line(header), "-" * len(line(header)), *(line(r) for r in rows),
           f"GEMM bound: {gemm / 1e9:.0f} GFLOP/s float32 matmul x "
           f"{training_flops() / 1e9:.2f} GFLOP per training sample = "
           f"{bound:.0f} samples/s"]
  versions = {k: v for r in records for k, v in r.get("versions", {}).items()}
  cpus = sorted({r["cpus"] for r in records if "cpus" in r})
  if versions:
    lines.append(", ".join(f"{k} {v}" for k, v in versions.items())
                 + "".join(f"; {c} CPU cores" for c in cpus))
  return "\n".join(lines)


def record_set(records: Sequence[dict], argv: Sequence[str], git: dict,
               now: datetime.datetime | None = None) -> dict:
  """The records of one run with what they ran on: JSON-ready.

  Args:
    records: the run's records (`_record`, the main job's phases).
    argv: the command line's arguments after ``python -m vtl.bench``.
    git: the code's `git_state`.
    now: when the run ended, local time with its offset (default: now).
  """
  now = now or datetime.datetime.now().astimezone()
  return {"format_version": FORMAT_VERSION,
          "date": now.isoformat(timespec="seconds"),
          "commit": git["commit"],
          "uncommitted_changes": git["uncommitted_changes"],
          "command": shlex.join(["python", "-m", "vtl.bench", *argv]),
          "hostname": socket.gethostname(),
          "machine": provenance.machine_state(
              provenance.VERSIONED + ("torch",)),
          "records": list(records)}


def default_json_path(now: datetime.datetime, hostname: str,
                      directory: pathlib.Path = BENCHMARKS_DIR) -> pathlib.Path:
  """``directory/<YYYY-MM-DD>-<hostname>.json``, or with ``-2``, ``-3``, ...
  before ``.json`` when an earlier run of the day wrote that file."""
  stem = f"{now:%Y-%m-%d}-{re.sub(r'[^A-Za-z0-9._-]', '_', hostname)}"
  path, n = directory / f"{stem}.json", 1
  while path.exists():
    n += 1
    path = directory / f"{stem}-{n}.json"
  return path


def write_record_set(path: str | os.PathLike, records: dict) -> None:
  """Writes a `record_set` to `path` as JSON, creating its directory."""
  provenance.write_record(path, records, indent=2)


def read_record_set(path: str | os.PathLike) -> dict:
  """A record set `write_record_set` wrote, in this format: one of format 1
  (its core count and versions at the top, no CPU model) gets a "machine"
  of those, its CPU unknown (None).

  Raises:
    ValueError: for a file of another format version (or none: the bare
      lists of records earlier benchmarks wrote).
  """
  loaded = json.loads(pathlib.Path(path).read_text())
  version = loaded.get("format_version") if isinstance(loaded, dict) else None
  if version == 1:
    loaded = dict(loaded, format_version=FORMAT_VERSION, machine={
        "cpu": None, "cpu_features": None, "cpus": loaded.pop("cpus", None),
        "system": None, "versions": loaded.pop("versions", {}),
        "xla_flags": None})
  elif version != FORMAT_VERSION:
    raise ValueError(f"{path} is not a vtl.bench record set of format 1 or "
                     f"{FORMAT_VERSION} (found {version!r}); rerun "
                     "python -m vtl.bench to measure again")
  return loaded


def _int_list(text: str) -> list[int]:
  try:
    values = [int(v) for v in text.split(",")]
  except ValueError:
    raise argparse.ArgumentTypeError(
        f"expected comma-separated integers, got {text!r}") from None
  if any(v < 1 for v in values):
    raise argparse.ArgumentTypeError(f"ensemble sizes must be >= 1: {text!r}")
  return values


def _impl_list(text: str) -> list[str]:
  impls = text.split(",")
  unknown = [i for i in impls if i not in IMPLS]
  if unknown:
    raise argparse.ArgumentTypeError(
        f"unknown implementation(s) {unknown}; choose from {list(IMPLS)}")
  return impls


def main(argv: Sequence[str] | None = None) -> None:
  parser = argparse.ArgumentParser(
      prog="python -m vtl.bench",
      description="Training throughput of the paper's network.")
  parser.add_argument("--impl", type=_impl_list, default=list(IMPLS),
                      help="comma-separated, from %s (default: all)" % (IMPLS,))
  parser.add_argument("--members", type=_int_list, default=[1, 2, 4, 8, 16],
                      help="ensemble sizes E (default: 1,2,4,8,16)")
  parser.add_argument("--steps", type=int, default=4,
                      help="training steps per member per timed call")
  parser.add_argument("--repeats", type=int, default=3,
                      help="timed calls after one warm-up call")
  parser.add_argument("--json", type=pathlib.Path, default=None,
                      help="write the record set to this JSON file (default: "
                      f"{BENCHMARKS_DIR}/<YYYY-MM-DD>-<hostname>.json)")
  parser.add_argument("--main", metavar="CONFIG", default=None,
                      help="also time the phases of the main job with CONFIG")
  parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
  parser.add_argument("--worker-members", type=int, default=1,
                      help=argparse.SUPPRESS)
  argv = sys.argv[1:] if argv is None else list(argv)
  args = parser.parse_args(argv)
  if args.steps < 1 or args.repeats < 1:
    parser.error("--steps and --repeats must be at least 1")
  if args.worker:
    return _worker(args)
  if "torch" in args.impl and importlib.util.find_spec("torch") is None:
    parser.error("--impl torch needs PyTorch: pip install -e '.[bench]'")

  common = ["--steps", str(args.steps), "--repeats", str(args.repeats)]
  gemm = _run_worker(["--worker", "gemm"])["gemm_flops_per_s"]
  records = []
  for impl in args.impl:
    for members in args.members:
      record = _run_worker(["--worker", impl, "--worker-members", str(members),
                            *common])
      record["gemm_bound_fraction"] = gemm_bound_fraction(
          record["samples_per_s"], gemm)
      record["gemm_flops_per_s"] = gemm
      records.append(record)
      print(f"{impl} E={members}: {record['samples_per_s']:.1f} samples/s",
            file=sys.stderr, flush=True)
  print(format_table(records, gemm))
  if args.main:
    phases = main_job_phases(args.main)
    print("main job: " + json.dumps(phases, indent=2))
    records.append({"impl": "main_job", **phases})
  result = record_set(records, argv, provenance.git_state())
  path = args.json or default_json_path(
      datetime.datetime.fromisoformat(result["date"]), result["hostname"])
  write_record_set(path, result)
  print(f"records written to {path}", file=sys.stderr)


if __name__ == "__main__":
  main()
