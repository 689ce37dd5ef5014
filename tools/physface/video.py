"""Videos people press play on: an infer run side by side with the capture and the linear rig (MP4).

One frame of the video shows, left to right, the capture, the linear blendshape rig, the model without contact and
the model with IPC, all from the same fixed camera (the identity's front, framed on its neutral face); the rig and
model panels are coloured by their per-vertex distance to the capture [mm] with one colour scale for the whole
video (its bar on the last panel). A second row shows the same panels in close-up on the lips, where contact acts.
Rendered off-screen with pyvista, encoded with imageio-ffmpeg (H.264, yuv420p: what browsers and players take).
"""

from __future__ import annotations

import logging
import os

import numpy as np

from .io import atomic_path

log = logging.getLogger("physface.video")

SKIN = "#d9b38c"


def error_scale(panels: dict, reference: np.ndarray | None, percentile: float = 99.0) -> float:
    """The colour scale's top [mm]: a high percentile of every coloured panel's per-vertex error (at least 0.1)."""
    if reference is None:
        return 1.0
    errs = [np.linalg.norm(p - reference, axis=-1).ravel() for n, p in panels.items() if n != "capture"]
    return float(max(0.1, np.percentile(np.concatenate(errs), percentile))) if errs else 1.0


def render_video(path, panels: dict[str, np.ndarray], faces: np.ndarray, neutral: np.ndarray,
                 reference: np.ndarray | None = None, lip_mask: np.ndarray | None = None, fps: float = 30.0,
                 panel_px: int = 320, progress: bool = False) -> dict:  # fmt: skip
    """Write the MP4 at ``path``: ``panels`` name -> (T,V,3) faces [mm] (in order; "capture" is drawn in skin
    colour), coloured by the distance to ``reference`` (T,V,3) when given; with ``lip_mask`` (V,) a close-up row
    on the lips. Returns {frames, panels, error_scale_mm, size}."""
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv
    from tqdm.auto import tqdm

    names = list(panels)
    T = len(next(iter(panels.values())))
    if any(len(p) != T for p in panels.values()) or (reference is not None and len(reference) < T):
        raise ValueError("every panel (and the reference) needs the same number of frames")
    top = error_scale(panels, reference)
    rows = 2 if lip_mask is not None and np.any(lip_mask) else 1
    size = (panel_px * len(names), panel_px * rows)
    size = (size[0] + size[0] % 2, size[1] + size[1] % 2)  # H.264 wants even sizes
    pv.OFF_SCREEN = True
    plotter = pv.Plotter(shape=(rows, len(names)), off_screen=True, window_size=size, border=False)
    tri = np.hstack([np.full((len(faces), 1), 3), faces]).ravel()
    neutral = np.asarray(neutral, np.float64)
    centre, extent = neutral.mean(0), float(np.ptp(neutral, axis=0).max())
    meshes = []
    for r in range(rows):
        for j, name in enumerate(names):
            plotter.subplot(r, j)
            mesh = pv.PolyData(np.asarray(panels[name][0], np.float64), tri)
            colour = reference is not None and name != "capture"
            if colour:
                mesh["error_mm"] = np.zeros(len(neutral))
                bar = r == 0 and j == len(names) - 1
                plotter.add_mesh(mesh, scalars="error_mm", clim=(0.0, top), cmap="viridis", smooth_shading=True,
                                 show_scalar_bar=bar,
                                 scalar_bar_args={"title": "error to capture [mm]", "n_labels": 3, "fmt": "%.2f",
                                                  "vertical": False, "position_x": 0.1, "position_y": 0.02,
                                                  "width": 0.8, "height": 0.1, "title_font_size": 12,
                                                  "label_font_size": 11})  # fmt: skip
            else:
                plotter.add_mesh(mesh, color=SKIN, smooth_shading=True)
            meshes.append((mesh, name, colour))
            if r == 0:
                plotter.add_text(name, font_size=9)
                # room below the face for the colour bar
                focus, distance = centre - [0.0, 0.15 * extent, 0.0], 2.6 * extent
            else:
                lips = neutral[np.asarray(lip_mask, bool)]
                focus, distance = lips.mean(0), 2.2 * max(float(np.ptp(lips, axis=0).max()), 1.0)
            plotter.camera_position = [tuple(focus + [0.0, 0.0, distance]), tuple(focus), (0.0, 1.0, 0.0)]
            plotter.camera.view_angle = 30.0
    with atomic_path(path, suffix=".mp4") as tmp:
        plotter.open_movie(str(tmp), framerate=fps, quality=7)
        for t in tqdm(range(T), desc="video", unit="frame", disable=not progress):
            for mesh, name, colour in meshes:
                mesh.points = np.asarray(panels[name][t], np.float64)
                if colour:
                    mesh["error_mm"] = np.linalg.norm(panels[name][t] - reference[t], axis=-1)
            plotter.write_frame()
        plotter.close()
    log.info("wrote %s: %d frames, %s, error scale 0-%.2f mm", path, T, " | ".join(names), top)
    return {"frames": T, "panels": names, "error_scale_mm": top, "size": list(size)}
