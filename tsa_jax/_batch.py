"""Batches over devices: `vmap`, sharded along the batch axis when several
devices are present (GPUs, or CPU devices from
`XLA_FLAGS=--xla_force_host_platform_device_count=N`)."""

from __future__ import annotations

import jax
from jax.sharding import PartitionSpec as P


def sharded_vmap(fn, in_axes=0, devices=None):
    """`jax.vmap(fn, in_axes)` whose batch is split over `devices` (default: all).

    Arguments with a batch axis must carry it first (`in_axes` entries 0 or None).
    With one device, or a batch that does not divide evenly, it is plain `vmap`:
    the same numbers, one device doing the work.
    """
    devices = list(jax.devices() if devices is None else devices)
    batched = jax.vmap(fn, in_axes=in_axes)
    if len(devices) == 1:
        return batched
    mesh = jax.sharding.Mesh(devices, ("batch",))

    def spec(axis):
        if axis is None:
            return P()
        if axis != 0:
            raise ValueError("sharded_vmap needs the batch axis first (in_axes 0 or None)")
        return P("batch")

    def call(*args):
        axes = list(in_axes) if isinstance(in_axes, (tuple, list)) else [in_axes] * len(args)
        sizes = {
            leaf.shape[0]
            for a, ax in zip(args, axes, strict=True)
            if ax is not None
            for leaf in jax.tree_util.tree_leaves(a)
        }
        if len(sizes) != 1 or next(iter(sizes)) % len(devices):
            return batched(*args)
        in_specs = tuple(spec(ax) for ax in axes)
        # Each device runs its own slice of the batch, so shard_map's check that
        # scan carries are replicated or varying consistently does not apply.
        return jax.shard_map(batched, mesh=mesh, in_specs=in_specs, out_specs=P("batch"), check_vma=False)(*args)

    return call
