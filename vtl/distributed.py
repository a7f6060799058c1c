"""Devices and processes: the ensemble's member axis sharded over all of them.

One code path serves one CPU, a GPU node and several hosts:

- `initialize(config.distributed)` joins the processes of a multi-process
  run (`jax.distributed.initialize`), from the config or the environment
  (``JAX_COORDINATOR_ADDRESS``, a Slurm job step of several tasks); a lone
  process is left alone.
- `ensemble_mesh()` is a 1-D `Mesh` named ``"ensemble"`` over every device
  of every process.
- `shard_members(fn, mesh, in_axes)` runs a function written for a stack of
  members (`ensemble.member_vmap`) with the member axis split over the mesh
  (`jax.shard_map`): each device computes its own members, the shared
  arguments (the dataset) are replicated, nothing is communicated. An
  ensemble of E members on n devices with E not a multiple of n is padded
  inside the jitted call to the next multiple with copies of its first
  members; the copies are dropped before anything leaves the call, so every
  array outside holds the E real members.
- `put_members`, `put_replicated` and `to_host` move host arrays onto the
  mesh and back, the same way for one process and many.

Member arrays of E members live sharded over the mesh when n divides E, and
replicated otherwise (`member_sharding`): a member's training state is a few
MB, the activations of its steps, which stay sharded, are what fill a device.
"""

from __future__ import annotations

import functools
import logging
import os
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "ensemble"

log = logging.getLogger("vtl")


def _slurm_tasks() -> int:
  """Tasks of the enclosing Slurm job step (1 outside Slurm)."""
  if "SLURM_JOB_ID" not in os.environ or "SLURM_PROCID" not in os.environ:
    return 1
  return int(os.environ.get("SLURM_STEP_NUM_TASKS",
                            os.environ.get("SLURM_NTASKS", "1")))


def initialize(config: ml_collections.ConfigDict) -> bool:
  """Joins this process to a multi-process run if one is configured.

  Configured means `config.coordinator_address` or $JAX_COORDINATOR_ADDRESS
  is set (then `num_processes` and `process_id` come from the config, else
  from JAX's detection of the cluster), or the process is one task of a Slurm
  step of several (then JAX reads everything from Slurm). Must run before
  anything touches a device. Returns whether the run is multi-process.

  Raises:
    ValueError: for a process count or id without a coordinator address, or
      an address without them outside a cluster JAX recognises.
  """
  if jax.distributed.is_initialized():
    return True
  address = (config.coordinator_address
             or os.environ.get("JAX_COORDINATOR_ADDRESS", ""))
  processes = config.num_processes or None
  process_id = config.process_id if config.process_id >= 0 else None
  slurm = _slurm_tasks() > 1
  if not address and not slurm:
    if processes is not None or process_id is not None:
      raise ValueError(
          f"distributed.num_processes={config.num_processes} and "
          f"distributed.process_id={config.process_id} are set but no "
          "coordinator is: set distributed.coordinator_address=HOST:PORT (or "
          "$JAX_COORDINATOR_ADDRESS) to process 0's host and a free port, the "
          "same in every process")
    return False
  if address and not slurm and (processes is None or process_id is None):
    raise ValueError(
        f"the coordinator address {address!r} is set but not how many "
        "processes there are or which one this is: set "
        "distributed.num_processes=N and distributed.process_id=I "
        "(0 <= I < N, 0 on the coordinator's host) in every process")
  if process_id is not None and processes is not None and not (
      0 <= process_id < processes):
    raise ValueError(f"distributed.process_id={process_id} must lie in "
                     f"[0, {processes}) (distributed.num_processes)")
  # Cross-process collectives of CPU devices (the gather of each epoch's
  # losses); GPUs and TPUs bring their own.
  jax.config.update("jax_cpu_collectives_implementation",
                    config.cpu_collectives)
  jax.distributed.initialize(address or None, processes, process_id)
  log.info("process %d of %d, %d of %d devices here", jax.process_index(),
           jax.process_count(), jax.local_device_count(), jax.device_count())
  return True


def is_main_process() -> bool:
  """True on the process that writes metrics, plots and reports (process 0)."""
  return jax.process_index() == 0


def barrier(name: str) -> None:
  """Waits until every process has reached the barrier `name`."""
  if jax.process_count() > 1:
    multihost_utils.sync_global_devices(name)


def main_process_first(fn: Callable[[], Any], name: str) -> Any:
  """`fn()` on process 0, then on the others (e.g. build a dataset once)."""
  if is_main_process():
    out = fn()
    barrier(name)
  else:
    barrier(name)
    out = fn()
  return out


def ensemble_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
  """A 1-D mesh, axis "ensemble", over `devices` (default: all, of all processes)."""
  return Mesh(np.asarray(devices if devices is not None else jax.devices()),
              (AXIS,))


def padded_count(count: int, mesh: Mesh) -> int:
  """`count` members rounded up to a multiple of the mesh's devices."""
  return -(-count // mesh.size) * mesh.size


def member_sharding(mesh: Mesh, count: int) -> NamedSharding:
  """Where arrays of `count` members live: split over the mesh when it
  divides them, else replicated."""
  return NamedSharding(mesh, P(AXIS) if count % mesh.size == 0 else P())


def _put(x, sharding: NamedSharding) -> jax.Array:
  """Host value `x`, the same in every process, as a global array."""
  if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype,
                                                          jax.dtypes.prng_key):
    impl = jax.random.key_impl(x)
    return jax.random.wrap_key_data(_put(jax.random.key_data(x), sharding),
                                    impl=impl)
  x = np.asarray(x)
  return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def put_members(tree: Any, mesh: Mesh) -> Any:
  """Stacked member arrays (leading axis E) onto the mesh (`member_sharding`)."""
  count = jax.tree_util.tree_leaves(tree)[0].shape[0]
  sharding = member_sharding(mesh, count)
  return jax.tree_util.tree_map(lambda x: _put(x, sharding), tree)


def put_replicated(tree: Any, mesh: Mesh) -> Any:
  """Arrays every member shares (the dataset), a full copy on every device."""
  sharding = NamedSharding(mesh, P())
  return jax.tree_util.tree_map(lambda x: _put(x, sharding), tree)


def with_member_sharding(abstract: Any, mesh: Mesh) -> Any:
  """`jax.eval_shape` output of member arrays, with where they live (to
  restore a checkpoint straight onto the mesh, in every process)."""
  count = jax.tree_util.tree_leaves(abstract)[0].shape[0]
  sharding = member_sharding(mesh, count)
  return jax.tree_util.tree_map(
      lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding),
      abstract)


@functools.partial(jax.jit, static_argnums=1)
def _replicate(x, sharding):
  return jax.lax.with_sharding_constraint(x, sharding)


def to_host(tree: Any) -> Any:
  """Device arrays as numpy, in full in every process (gathered if sharded
  over several processes)."""
  def one(x):
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
      if not x.is_fully_replicated:
        x = _replicate(x, NamedSharding(x.sharding.mesh, P()))
      return np.asarray(x.addressable_data(0))
    return np.asarray(x)
  return jax.tree_util.tree_map(one, tree)


def shard_members(fn: Callable, mesh: Mesh, in_axes: Sequence[int | None]):
  """`fn` (member arrays on axis 0 where `in_axes` is 0, shared where None)
  with its members split over `mesh`; to be called under `jax.jit`.

  Each device runs `fn` on its own members; padding members (copies of the
  first ones, when the mesh does not divide E) are added inside and dropped
  from every output, whose leading axis is E. The result is that of `fn`.
  """
  specs = tuple(P(AXIS) if axis == 0 else P() for axis in in_axes)
  # No collectives inside, so nothing to check of which values vary over the
  # mesh (the check rejects scans whose carry starts as a constant).
  mapped = jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=P(AXIS),
                         check_vma=False)

  def sharded(*args):
    members = [a for a, axis in zip(args, in_axes) if axis == 0]
    count = jax.tree_util.tree_leaves(members)[0].shape[0]
    padded = padded_count(count, mesh)
    if padded != count:
      take = jnp.arange(padded) % count
      pad = lambda x: jax.lax.with_sharding_constraint(  # noqa: E731
          x[take], NamedSharding(mesh, P(AXIS)))
      args = tuple(jax.tree_util.tree_map(pad, a) if axis == 0 else a
                   for a, axis in zip(args, in_axes))
    out = mapped(*args)
    sharding = member_sharding(mesh, count)
    return jax.tree_util.tree_map(
        lambda x: jax.lax.with_sharding_constraint(x[:count], sharding), out)

  return sharded
