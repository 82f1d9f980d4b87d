"""PPO across processes (`torchrun`): this process's share of the environments and the reductions.

Launched as ``torchrun --nproc-per-node K $(which softtrack) train ...``: torchrun sets RANK,
WORLD_SIZE, LOCAL_RANK and the rendezvous; ``Ranks.from_environment`` joins the process group
(gloo on the CPU, NCCL on CUDA). Rank r steps environments r·N/K .. (r+1)·N/K − 1 of the N given by
``--envs``; every rank holds the same networks and draws the same random numbers (action noise for
all N environments, the same minibatch permutation), so only sample sums travel: gradients, the
update's statistics, and the few per-rollout tensors whose exact order matters (the critic's inputs
for its normaliser, advantages for their normalisation, values and returns for the diagnostics).

Hand-written rather than torch's DistributedDataParallel because the update is not one forward and
backward per rank: the report's guards (replay check, KL stop, separate gradient-norm limits) need
the batch-wide values after every minibatch, and a minibatch is a slice of the global permutation.
In one process every method is the identity, so single-process training is unchanged bit for bit.
"""

from __future__ import annotations

import os

import torch


def _local_rank() -> int:
    return int(os.environ.get("LOCAL_RANK", "0"))  # torchrun's index of this process on its machine


class Ranks:
    """The processes of one training run (``world`` 1: this process alone)."""

    def __init__(self, rank: int = 0, world: int = 1, backend: str | None = None):
        self.rank, self.world, self.backend = rank, world, backend
        # NCCL moves CUDA tensors only: what travels goes through this rank's GPU (rollout buffers live on the host)
        self.comm_device = torch.device(f"cuda:{_local_rank()}") if backend == "nccl" \
            else torch.device("cpu")

    @classmethod
    def from_environment(cls, device: str) -> Ranks:
        """Join torchrun's process group where WORLD_SIZE > 1 (gloo for a CPU device, NCCL for CUDA)."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        import torch.distributed as dist

        backend = "nccl" if device.startswith("cuda") else "gloo"
        if backend == "nccl":
            torch.cuda.set_device(_local_rank())
        if not dist.is_initialized():
            dist.init_process_group(backend)
        return cls(dist.get_rank(), dist.get_world_size(), backend)

    @property
    def main(self) -> bool:
        return self.rank == 0

    def device(self, device: str) -> str:
        """Each rank its own GPU (LOCAL_RANK) when the device is plain ``cuda``."""
        if self.world > 1 and device == "cuda":
            return f"cuda:{_local_rank()}"
        return device

    def part(self, n_envs: int) -> tuple[int, int]:
        """(offset, count) of this rank's environments; --envs must split evenly."""
        if n_envs % self.world:
            raise ValueError(f"--envs {n_envs} does not split evenly over {self.world} processes")
        k = n_envs // self.world
        return self.rank * k, k

    def info(self, n_envs: int) -> dict:
        return {"world_size": self.world, "backend": self.backend, "envs_per_process": n_envs // self.world}

    # ---- reductions (identity in one process) -------------------------------------------
    def all_reduce(self, t: torch.Tensor, op: str = "sum") -> torch.Tensor:
        """In place (through the communication device when ``t`` lives elsewhere)."""
        import torch.distributed as dist

        c = t.to(self.comm_device)
        dist.all_reduce(c, op=dist.ReduceOp.SUM if op == "sum" else dist.ReduceOp.MAX)
        if c is not t:
            t.copy_(c)
        return t

    def mean_part(self, x: torch.Tensor, count: int) -> torch.Tensor:
        """The mean of ``x`` over all ranks' samples, as this rank's share: one process ``x.mean()``;
        several: ``x.sum() / count`` (the shares then sum to the mean)."""
        return x.mean() if self.world == 1 else x.sum() / count

    def total(self, value: float) -> float:
        """Sum of a scalar over ranks."""
        if self.world == 1:
            return float(value)
        return float(self.all_reduce(torch.tensor([float(value)], dtype=torch.float64))[0])

    def maximum(self, value: float) -> float:
        if self.world == 1:
            return float(value)
        return float(self.all_reduce(torch.tensor([float(value)], dtype=torch.float64), "max")[0])

    def any(self, flag: bool) -> bool:
        return self.maximum(1.0 if flag else 0.0) > 0

    def sum_gradients(self, params: list[torch.Tensor]) -> None:
        """All-reduce (sum) the gradients of ``params`` in one flat buffer."""
        if self.world == 1:
            return
        grads = [p.grad for p in params if p.grad is not None]
        if not grads:
            return
        flat = self.all_reduce(torch.cat([g.reshape(-1) for g in grads]))
        i = 0
        for g in grads:
            g.copy_(flat[i:i + g.numel()].view_as(g))
            i += g.numel()

    def gather_envs(self, x: torch.Tensor) -> torch.Tensor:
        """(T, n_local, ...) -> (T, N, ...): every rank's environments side by side, in global order."""
        if self.world == 1:
            return x
        import torch.distributed as dist

        c = x.contiguous().to(self.comm_device)
        parts = [torch.empty_like(c) for _ in range(self.world)]
        dist.all_gather(parts, c)
        return torch.cat(parts, dim=1).to(x.device)

    def sum_counts(self, counts: dict) -> dict:
        """Key-wise sums of per-rank counters (a rank may lack keys the others have)."""
        if self.world == 1:
            return counts
        import torch.distributed as dist

        every = [None] * self.world
        dist.all_gather_object(every, counts)
        out: dict = {}
        for c in every:
            for k, v in c.items():
                out[k] = out.get(k, 0) + v
        return out

    def same_everywhere(self, digest: str, what: str) -> None:
        """Raise where the ranks' digests of ``what`` differ (their networks must stay one)."""
        if self.world == 1:
            return
        import torch.distributed as dist

        every = [None] * self.world
        dist.all_gather_object(every, digest)
        if len(set(every)) > 1:
            from softtrack.rl.errors import TrainingGuardError

            raise TrainingGuardError(f"{what}: the {self.world} processes hold different weights ({every})")

    def close(self, finished: bool = False) -> None:
        """``finished``: every rank ended its training, so they meet at a barrier and destroy the group together."""
        if self.world > 1:
            import torch.distributed as dist

            if dist.is_initialized():
                if finished:
                    dist.barrier()
                dist.destroy_process_group()
