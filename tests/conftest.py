"""Shared test fixtures and builders (hand-built tiny inputs)."""

from __future__ import annotations

import os

# before numpy loads: multithreaded BLAS is erratic on small VMs; pyvista renders off-screen through EGL
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

# tests use tiny problems, where a second thread only costs synchronization (badly so on a loaded machine)
torch.set_num_threads(1)


def pytest_addoption(parser):
    parser.addoption("--device", default="cpu", help="torch device of the tests taking the device fixture: cpu, cuda")


@pytest.fixture(scope="session")
def device(request) -> torch.device:
    """The torch device of ``--device`` (default cpu); with a CUDA device torch cannot see, the tests that take
    this fixture are skipped."""
    dev = torch.device(request.config.getoption("--device"))
    if dev.type == "cuda" and not torch.cuda.is_available():
        pytest.skip(f"--device {dev}: torch {torch.__version__} sees no CUDA device")
    if dev.type == "cuda" and (dev.index or 0) >= torch.cuda.device_count():
        pytest.skip(f"--device {dev}: torch sees {torch.cuda.device_count()} CUDA device(s)")
    return dev


def skip_unless_cpu(device: torch.device, what: str) -> None:
    """Skip a test of something that runs on the CPU only (``what``) when the tests run on another device."""
    if device.type != "cpu":
        pytest.skip(f"{what} runs on the CPU only, not on {device}")


def box_surface(extents, corner=(0.0, 0.0, 0.0), subdivide: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-oriented box surface [mm], minimum corner at ``corner``: (V (8,3), F (12,3)), each
    triangle split into four ``subdivide`` times."""
    import trimesh

    m = trimesh.creation.box(extents=extents)
    for _ in range(subdivide):
        m = m.subdivide()
    V = np.asarray(m.vertices, np.float64) + np.asarray(extents, np.float64) / 2 + np.asarray(corner, np.float64)
    return V, np.asarray(m.faces, np.int64)


def concat_surfaces(*meshes) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate triangle surfaces into one (V,F)."""
    V = np.concatenate([m[0] for m in meshes], axis=0)
    offs = np.cumsum([0] + [len(m[0]) for m in meshes[:-1]])
    F = np.concatenate([m[1] + o for m, o in zip(meshes, offs, strict=True)], axis=0)
    return V, F


def make_two_blocks(gap_mm: float, spacing_mm: float = 2.0, subdivide: int = 0):
    """Two 5 x 4 x 4 mm blocks side by side along x, ``gap_mm`` apart (0: touching), as one face surface.

    The gap is far thinner than a cell, so cells straddling it are duplicated (virtual copies) and the lattice
    falls into two pieces. Returns (hexmesh, embedding); embedding["face"] holds the vertices of block A
    (x in [0, 5]; 0..7 without subdivision) and then those of block B (x in [5 + gap, 10 + gap]; 8..15).
    """
    from physface.voxelize import VoxelizeConfig, voxelize

    a = box_surface((5.0, 4.0, 4.0), subdivide=subdivide)
    b = box_surface((5.0, 4.0, 4.0), corner=(5.0 + gap_mm, 0.0, 0.0), subdivide=subdivide)
    hexmesh, embedding, _ = voxelize(concat_surfaces(a, b), None, None, VoxelizeConfig(spacing_mm=spacing_mm))
    return hexmesh, embedding
