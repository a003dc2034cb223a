"""Multi-process data parallel: `torchrun` environment, gloo on CPU / NCCL on CUDA, and a CPU spawner.

`torchrun --nproc_per_node 2 -m depthkit.training CONFIG.yaml` sets RANK/WORLD_SIZE/
MASTER_ADDR/MASTER_PORT; `init_from_env` then joins the process group and the trainer
wraps the model in DistributedDataParallel. `spawn_cpu` does the same without torchrun
(one Python call, `torch.multiprocessing.spawn`), used by the tests.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def active(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_from_env(cuda: bool) -> DistInfo:
    """Join the process group when WORLD_SIZE > 1 (gloo on CPU, NCCL on CUDA); else single process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if cuda else "gloo")
    return DistInfo(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def barrier(info: DistInfo) -> None:
    if info.active:
        import torch.distributed as dist

        dist.barrier()


def broadcast_flag(info: DistInfo, flag: bool) -> bool:
    """Rank 0's `flag` on every rank (so all ranks stop training at the same epoch)."""
    if not info.active:
        return flag
    import torch
    import torch.distributed as dist

    t = torch.tensor([1 if flag else 0], dtype=torch.int32)
    dist.broadcast(t, src=0)
    return bool(t.item())


def shutdown(info: DistInfo) -> None:
    if info.active:
        import torch.distributed as dist

        if dist.is_initialized():
            dist.destroy_process_group()


def _worker(rank: int, world: int, port: int, config: dict[str, Any], dataset: Any) -> None:
    os.environ.update({"RANK": str(rank), "WORLD_SIZE": str(world), "LOCAL_RANK": str(rank),
                       "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})
    from depthkit.training.trainer import train

    result = train(config, dataset=dataset)
    out = Path(config["out_dir"]) / f"ddp_rank{rank}.json"
    from depthkit.io.atomic import write_json

    write_json(out, {"rank": rank, "world_size": world, "weights_checksum": result["weights_checksum"]})


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def spawn_cpu(config: dict[str, Any], dataset: Any = None, world_size: int = 2) -> list[dict[str, Any]]:
    """Train with `world_size` CPU processes (gloo); returns each rank's {rank, weights_checksum}."""
    import torch.multiprocessing as mp

    mp.spawn(_worker, args=(world_size, free_port(), config, dataset), nprocs=world_size, join=True)
    return [json.loads((Path(config["out_dir"]) / f"ddp_rank{r}.json").read_text()) for r in range(world_size)]
