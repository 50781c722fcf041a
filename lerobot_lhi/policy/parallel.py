"""Data-parallel training (``accelerate launch`` / ``torchrun`` over ``lerobot-train``): each process holds a shard
of every batch and DDP averages the processes' gradients. In one process (no ``torch.distributed`` group) every
helper here is the identity.

The policy's losses are RMSEs over masked frames (c = 0 for the insertion module, c = 1 for the recovery module),
not means of per-sample losses: the mean of the shards' RMSEs is neither the batch's RMSE nor is its gradient the
batch's (a shard with no recovery frame contributes a zero recovery gradient, halving it on 2 processes). So the
policy sums its loss ingredients over the processes (:func:`sum_over_ranks`) before taking the roots: every process
then holds the global batch's loss, and DDP's average of the gradients is that loss's exact gradient.
"""

from __future__ import annotations

from torch import Tensor


def world() -> tuple[int, int]:
    """(rank, number of processes) of the default ``torch.distributed`` group; (0, 1) without one."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def sum_over_ranks(x: Tensor) -> Tensor:
    """``x`` summed over the processes, differentiably: the backward sums the gradients too, so after DDP divides
    by the number of processes each shard's ingredients get the gradient of the global loss. A collective: every
    process must call it, in the same order."""
    if world()[1] == 1:
        return x
    from torch.distributed.nn.functional import all_reduce

    return all_reduce(x)


def gather_over_ranks(obj) -> list:
    """Every process's ``obj`` (any picklable value, tensors of any length included), in rank order; ``[obj]`` in
    one process. A collective."""
    if world()[1] == 1:
        return [obj]
    import torch.distributed as dist

    out = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out
