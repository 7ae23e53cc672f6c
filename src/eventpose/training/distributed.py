"""The processes of one training: torchrun's environment, torch.distributed's process group, and
the few collectives the training loop needs.

``torchrun --nproc_per_node N -m eventpose train ...`` starts N processes with ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK`` (and the rendezvous' ``MASTER_ADDR`` / ``MASTER_PORT``) in their
environment. :func:`process_group` reads them and, for more than one process, initialises
torch.distributed with gloo on a CPU and nccl on CUDA; each process then takes the GPU
``cuda:LOCAL_RANK``. Without that environment (or with ``WORLD_SIZE=1``) it is one process and
nothing is initialised: every collective of :class:`ProcessGroup` is then the identity.

Rank 0 is the main process: it alone writes files. Whatever only rank 0 can decide (the run
folder's lock, an existing run) goes through :meth:`ProcessGroup.on_main`, which shares its
outcome, an error included, so that no rank waits for a rank that has failed.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

from eventpose.errors import InputError

log = logging.getLogger(__name__)

T = TypeVar("T")

#: the environment torchrun sets for each process it starts
ENV_KEYS = ("RANK", "WORLD_SIZE", "LOCAL_RANK")


@dataclass(frozen=True)
class ProcessGroup:
    """This process's place among the ``world_size`` processes of one training.

    ``rank`` 0 is the main process (the one that writes); ``local_rank`` indexes this machine's
    GPUs. With ``world_size`` 1 every method works without torch.distributed."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def all_gather(self, obj: Any) -> list[Any]:
        """Every rank's ``obj`` (any picklable value), in rank order, on every rank."""
        if not self.distributed:
            return [obj]
        import torch.distributed as dist

        gathered: list[Any] = [None] * self.world_size
        dist.all_gather_object(gathered, obj)
        return gathered

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's ``obj`` on every rank."""
        if not self.distributed:
            return obj
        import torch.distributed as dist

        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def sum(self, values: list[float]) -> list[float]:
        """The element-wise sum of ``values`` over the ranks (float64)."""
        if not self.distributed:
            return [float(v) for v in values]
        return [float(sum(column)) for column in zip(*self.all_gather([float(v) for v in values]))]

    def barrier(self) -> None:
        if self.distributed:
            import torch.distributed as dist

            dist.barrier()

    def on_main(self, fn: Callable[[], T]) -> T | None:
        """``fn()`` on rank 0 only (its result there; None elsewhere). An error it raises is
        raised on every rank, so that the other ranks stop instead of waiting: an InputError as
        a :class:`RankZeroError` with its message, anything else as a RuntimeError naming it."""
        if not self.distributed:
            return fn()
        result, failure = None, None
        if self.is_main:
            try:
                result = fn()
            except Exception as err:  # shared with the other ranks, then raised here as it was
                failure = err
        shared = self.broadcast(None if failure is None else _describe(failure))
        if failure is not None:
            raise failure
        if shared is not None:
            kind, fields = shared
            if kind == "input":
                raise RankZeroError(fields["message"], path=fields["path"], line=fields["line"], value=fields["value"])
            raise RuntimeError(f"rank 0 failed: {fields}")
        return result


class RankZeroError(InputError):
    """Rank 0's InputError, raised again on another process by :meth:`ProcessGroup.on_main`
    (rank 0 reports it; the command line leaves it to rank 0)."""


def _describe(err: Exception) -> tuple[str, Any]:
    """A picklable account of ``err`` that another rank raises again (:meth:`ProcessGroup.on_main`)."""
    if isinstance(err, InputError):
        value = None if err.value is None else str(err.value)
        return "input", {"message": err.message, "path": err.path, "line": err.line, "value": value}
    return "other", f"{type(err).__name__}: {err}"


def environment_group(environ: dict[str, str] | None = None) -> ProcessGroup:
    """The :class:`ProcessGroup` torchrun's environment describes (one process without it).
    InputError for values that are not whole numbers or do not fit together."""
    environ = os.environ if environ is None else environ
    if "WORLD_SIZE" not in environ:
        return ProcessGroup()
    values = {}
    for key in ENV_KEYS:
        raw = environ.get(key, "0")
        try:
            values[key] = int(raw)
        except ValueError:
            raise InputError(f"{key} must be a whole number (torchrun sets it)", path="environment", value=raw) from None
    rank, world_size, local_rank = values["RANK"], values["WORLD_SIZE"], values["LOCAL_RANK"]
    if world_size < 1 or not 0 <= rank < world_size or local_rank < 0:
        raise InputError("RANK, WORLD_SIZE and LOCAL_RANK do not fit together (0 <= RANK < WORLD_SIZE)",
                         path="environment", value=f"{rank}, {world_size}, {local_rank}")
    return ProcessGroup(rank, world_size, local_rank)


def process_device(group: ProcessGroup, device):
    """The torch device of this process for the configured ``device``: under torchrun a CUDA
    device is ``cuda:LOCAL_RANK`` (a configured index is an InputError: torchrun places the
    processes), and more processes than GPUs is an InputError; otherwise ``device`` itself."""
    import torch

    if not group.distributed or device.type != "cuda":
        return device
    if device.index is not None:
        raise InputError("under torchrun each process takes cuda:LOCAL_RANK; give device=cuda without an index",
                         path="config", value=str(device))
    if group.local_rank >= torch.cuda.device_count():
        raise InputError(f"LOCAL_RANK {group.local_rank} has no GPU ({torch.cuda.device_count()} here)",
                         path="environment", value=group.local_rank)
    return torch.device("cuda", group.local_rank)


#: how long a process waits on the way out for the others before it destroys the group anyway
TEARDOWN_TIMEOUT_S = 60.0


@contextlib.contextmanager
def process_group(environ: dict[str, str] | None = None) -> Iterator[ProcessGroup]:
    """The :class:`ProcessGroup` of this process (:func:`environment_group`) with torch.distributed
    initialised for the block when there is more than one process: gloo for CPU tensors, and
    nccl for CUDA tensors where there is CUDA (``"cpu:gloo,cuda:nccl"``: the small exchanges of
    Python objects go over gloo, the gradients over nccl). A group initialised already (by the
    caller's own script) is used as it is and left initialised; the one made here is destroyed
    at the end."""
    group = environment_group(environ)
    if not group.distributed:
        yield group
        return
    import torch
    import torch.distributed as dist

    if dist.is_initialized():
        if dist.get_world_size() != group.world_size or dist.get_rank() != group.rank:
            raise InputError("torch.distributed is initialised with another rank or world size than the environment "
                             "says", path="environment", value=f"{dist.get_rank()} of {dist.get_world_size()}")
        yield group
        return
    cuda = torch.cuda.is_available()
    if cuda and group.local_rank < torch.cuda.device_count():
        torch.cuda.set_device(group.local_rank)
    backend = "cpu:gloo,cuda:nccl" if cuda else "gloo"
    dist.init_process_group(backend=backend, rank=group.rank, world_size=group.world_size)
    if group.is_main:
        log.info("torch.distributed: %d processes, backend %s", group.world_size, backend)
    try:
        yield group
    finally:
        # every process reaches the end before any tears gloo down, on an error too (both ranks of
        # a stopped run leave together): a process that destroyed its group while another still
        # had a message in flight aborted that one in C++ ("terminate called without an active
        # exception", SIGABRT; seen in 3 of 6 runs of the two-process test). A process that is gone
        # fails the barrier after TEARDOWN_TIMEOUT_S, and the group is destroyed all the same.
        try:
            dist.monitored_barrier(timeout=datetime.timedelta(seconds=TEARDOWN_TIMEOUT_S))
        except RuntimeError as err:
            log.warning("torch.distributed: not every process reached the end (%s)", str(err).splitlines()[0])
        dist.destroy_process_group()


def broadcast_buffers(module) -> None:
    """Rank 0's buffers (BatchNorm running statistics) into ``module`` on every rank, in place:
    after it, every rank holds the model rank 0 saves. Nothing without torch.distributed."""
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return
    for buffer in module.buffers():
        dist.broadcast(buffer.data, src=0)
