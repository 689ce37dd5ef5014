"""Exports of face animation for people and other tools (never read back by a stage).

- an OBJ sequence (one file per frame, the face topology);
- a vertex-animation texture: an OpenEXR image of ``T`` rows (frames) by ``V`` columns (vertices), float32
  RGB = offset from the neutral face [mm], with a JSON sidecar (frame rate, counts, bounds, units), the way
  game engines and DCC tools import vertex animation;
- a PNG strip of a few frames rendered off-screen with pyvista.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .io import atomic_path


def write_obj_sequence(folder, frames: np.ndarray, faces: np.ndarray, stem: str = "frame") -> list[Path]:
    """frames (T,V,3) [mm], faces (F,3) -> folder/<stem>_0000.obj ... (each written atomically)."""
    import igl

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for t, V in enumerate(frames):
        path = folder / f"{stem}_{t:04d}.obj"
        with atomic_path(path) as tmp:
            igl.write_triangle_mesh(str(tmp), np.asarray(V, np.float64), np.asarray(faces, np.int64))
        paths.append(path)
    return paths


def write_vertex_animation(path, frames: np.ndarray, neutral: np.ndarray, fps: float = 30.0) -> dict:
    """OpenEXR vertex-animation texture of frames (T,V,3) - neutral (V,3) [mm], plus ``<path>.json``.

    Pixel (row t, column v) holds the offset of vertex v in frame t as float32 RGB (x, y, z) in mm.
    """
    import OpenEXR

    offsets = (np.asarray(frames, np.float64) - np.asarray(neutral, np.float64)[None]).astype(np.float32)
    if offsets.ndim != 3 or offsets.shape[2] != 3:
        raise ValueError(f"frames must be (T,V,3), got {np.shape(frames)}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path, suffix=".exr") as tmp:
        OpenEXR.File(header, {"RGB": np.ascontiguousarray(offsets)}).write(str(tmp))
    meta = {"format": "vertex animation texture", "rows": "frames", "columns": "vertices",
            "channels": {"R": "x offset", "G": "y offset", "B": "z offset"}, "units": "mm",
            "frames": int(offsets.shape[0]), "vertices": int(offsets.shape[1]), "fps": float(fps),
            "offset_min_mm": offsets.min(axis=(0, 1)).tolist(),
            "offset_max_mm": offsets.max(axis=(0, 1)).tolist()}  # fmt: skip
    with atomic_path(f"{path}.json", suffix=".json") as tmp:
        tmp.write_text(json.dumps(meta, indent=2))
    return meta


def read_vertex_animation(path) -> np.ndarray:
    """(T,V,3) float32 offsets [mm] of a texture written by :func:`write_vertex_animation`."""
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        return np.array(f.channels()["RGB"].pixels)


def render_strip(path, frames: np.ndarray, faces: np.ndarray, count: int = 6, size: int = 256,
                 scalars: np.ndarray | None = None, clim=None) -> None:  # fmt: skip
    """A PNG strip of ``count`` evenly spaced frames (T,V,3), optionally coloured by per-vertex ``scalars``."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True
    idx = np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int)
    tri = np.hstack([np.full((len(faces), 1), 3), faces]).ravel()
    plotter = pv.Plotter(shape=(1, len(idx)), off_screen=True, window_size=(size * len(idx), size))
    for j, t in enumerate(idx):
        plotter.subplot(0, j)
        mesh = pv.PolyData(np.asarray(frames[t], np.float64), tri)
        if scalars is not None:
            plotter.add_mesh(mesh, scalars=np.asarray(scalars[t]), clim=clim, cmap="viridis", show_scalar_bar=False)
        else:
            plotter.add_mesh(mesh, color="#d9b38c", smooth_shading=True)
        plotter.view_xy()
        plotter.add_text(f"frame {t}", font_size=8)
    with atomic_path(path, suffix=".png") as tmp:
        plotter.screenshot(str(tmp))
    plotter.close()
