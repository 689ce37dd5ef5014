"""Benchmark inputs: the standard boxes of 2 mm voxels with their x = 0 face fixed; a device synchronization for
timings."""

from __future__ import annotations

import numpy as np
import torch
from physface.lattice import HexMesh, box_lattice

#: name -> voxels of the standard 2 mm boxes (1k, 10.8k and 41.5k hexes)
BOXES = {"1k": (16, 16, 4), "10.8k": (30, 30, 12), "41.5k": (48, 48, 18)}


def box_problem(name: str, spacing: float = 2.0) -> tuple[HexMesh, np.ndarray]:
    """The box lattice and its fixed nodes (the x = 0 face)."""
    mesh = box_lattice(BOXES[name], spacing)
    return mesh, np.flatnonzero(mesh.nodes[:, 0] == 0.0)


def synchronize(device: torch.device) -> None:
    """Wait for the device's queued work (CUDA); a no-op on the CPU. Every timed section starts and ends with it."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
