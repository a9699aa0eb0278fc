"""Multi-process data parallel set-up: gloo on the CPU, NCCL on CUDA, under ``torchrun``.

``torchrun --nproc_per_node N -m sst_core.cli.train ...`` sets ``RANK``, ``WORLD_SIZE``
and ``LOCAL_RANK``; a process started otherwise is rank 0 of 1 and opens no group.
"""

from __future__ import annotations

import dataclasses
import os
import pickle

import torch


@dataclasses.dataclass
class Processes:
    """Where this process stands in the run.

    Attributes
    ----------
    rank, world : int
        This process's rank and the number of processes.
    device : torch.device
        The device this process trains on (its own GPU under CUDA).
    owns_group : bool
        Whether :func:`start` opened the process group (and :func:`stop` closes it).
    """

    rank: int
    world: int
    device: torch.device
    owns_group: bool


def start(device: str) -> Processes:
    """Join the run's process group (opening it where none is open) and pick the device.

    Parameters
    ----------
    device : str
        ``cpu`` or ``cuda``; with several processes on CUDA each takes its
        ``LOCAL_RANK``'s GPU.

    Returns
    -------
    Processes
    """
    rank = int(os.environ.get("RANK", 0))
    world = int(os.environ.get("WORLD_SIZE", 1))
    chosen = torch.device(device)
    owns = world > 1 and not torch.distributed.is_initialized()
    if owns:  # closed by stop(): see there
        torch.distributed.init_process_group("nccl" if chosen.type == "cuda" else "gloo")
    if chosen.type == "cuda" and world > 1:
        chosen = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        torch.cuda.set_device(chosen)
    return Processes(rank, world, chosen, owns)


def parallel(module: torch.nn.Module, processes: Processes) -> torch.nn.Module:
    """``module`` wrapped for data parallel training where there are several processes."""
    if processes.world == 1:
        return module
    return torch.nn.parallel.DistributedDataParallel(module)


def gather_objects(obj, world: int) -> tuple[list, tuple]:
    """Every rank's picklable ``obj``, in rank order, and the tensors that carried them.

    ``torch.distributed.all_gather_object`` drops its tensors when it returns, so a
    gloo worker thread may hold their last reference and free them later; freeing a
    tensor that Python has seen takes the GIL. A rank of the two-process test hung
    that way (gdb): its main thread, holding the GIL, destroyed the DDP reducer and
    with it the group, whose destructor joins the worker, which waited for the GIL
    to free an all-gather's tensor. Here the caller keeps the returned tensors until
    the group is gone (:func:`stop`), so no worker frees them.

    Parameters
    ----------
    obj : object
        Anything picklable.
    world : int
        The number of processes.

    Returns
    -------
    tuple
        ``(objects, tensors)``: every rank's ``obj`` and the tensors to keep.
    """
    payload = torch.frombuffer(bytearray(pickle.dumps(obj)), dtype=torch.uint8)
    size = torch.tensor([payload.numel()], dtype=torch.long)
    sizes = [torch.zeros_like(size) for _ in range(world)]
    torch.distributed.all_gather(sizes, size)
    padded = torch.zeros(int(max(sizes)), dtype=torch.uint8)
    padded[: payload.numel()] = payload
    received = [torch.empty_like(padded) for _ in range(world)]
    torch.distributed.all_gather(received, padded)
    objects = [pickle.loads(r[: int(n)].numpy().tobytes()) for r, n in zip(received, sizes)]
    return objects, (payload, size, sizes, padded, received)


def stop(processes: Processes, synchronise: bool = True) -> None:
    """Destroy the process group :func:`start` opened, if it did.

    A process that leaves with its gloo group alive can abort at exit ("terminate
    called without an active exception", pytorch/pytorch#190489): one rank of the
    two-process test run did, after a finished run. Another rank once hung in the
    group's destructor instead (see :func:`gather_objects`). Call it after the
    wrappers of :func:`parallel` are dropped, so that their reducers go while the group
    still lives and the group's own destruction (which joins gloo's worker threads)
    happens here.

    Parameters
    ----------
    processes : Processes
        What :func:`start` returned.
    synchronise : bool
        Wait for every rank first, so that no rank tears down while another still
        talks; after a failure it is off, since the other ranks may never come.
    """
    if processes.owns_group and torch.distributed.is_initialized():
        if synchronise:
            torch.distributed.barrier()
        torch.distributed.destroy_process_group()
        processes.owns_group = False
