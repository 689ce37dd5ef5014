"""Exports of face animation for people and other tools (never read back by a stage).

- an OBJ sequence (one file per frame, the face topology);
- a vertex-animation texture: an OpenEXR image of ``T`` rows (frames) by ``V`` columns (vertices), float32
  RGB = offset from the neutral face [mm], with a JSON sidecar (frame rate, counts, bounds, units), the way
  game engines and DCC tools import vertex animation;
- a USD point cache (``.usdc``): the face as one mesh with its points sampled per frame and, given the mandible,
  the bone as a mesh under an animated rigid transform; millimetres (``metersPerUnit`` 0.001), Y up, the frame
  rate as ``timeCodesPerSecond``: one animated asset that Blender, Houdini, Maya and Omniverse open;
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


def write_usd(path, frames: np.ndarray, faces: np.ndarray, fps: float = 30.0, jaw: np.ndarray | None = None,
              mandible: tuple[np.ndarray, np.ndarray] | None = None) -> None:  # fmt: skip
    """A USD point cache at ``path`` (.usdc or .usda): frames (T,V,3) [mm] of the mesh with triangles ``faces``
    (F,3) as ``/Face`` (points and extent sampled at time codes 0..T-1); with ``jaw`` (T,4,4) world mandible
    transforms (column vectors, rest -> frame) an ``/Mandible`` transform animated by them, holding the rest
    mandible mesh ``mandible`` (vertices (Vm,3) [mm], triangles) when given."""
    from pxr import Gf, Usd, UsdGeom, Vt

    frames = np.asarray(frames, np.float64)
    faces = np.asarray(faces, np.int64)
    if frames.ndim != 3 or frames.shape[2] != 3 or len(frames) == 0:
        raise ValueError(f"frames must be (T,V,3) with T >= 1, got {frames.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= frames.shape[1]:
        raise ValueError(f"faces must be (F,3) indices into the {frames.shape[1]} vertices")
    if jaw is not None and np.shape(jaw) != (len(frames), 4, 4):
        raise ValueError(f"jaw must be ({len(frames)},4,4), got {np.shape(jaw)}")
    T = len(frames)
    suffix = Path(path).suffix if Path(path).suffix in (".usdc", ".usda", ".usd") else ".usdc"
    with atomic_path(path, suffix=suffix) as tmp:
        os.unlink(tmp)  # USD creates the layer itself
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageMetersPerUnit(stage, 0.001)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(T - 1)
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        root = UsdGeom.Xform.Define(stage, "/Root")
        stage.SetDefaultPrim(root.GetPrim())

        def mesh(prim_path, points, tri):
            m = UsdGeom.Mesh.Define(stage, prim_path)
            m.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(tri)))
            m.CreateFaceVertexIndicesAttr(Vt.IntArray(tri.ravel().tolist()))
            m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            m.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
            return m, m.CreatePointsAttr(), m.CreateExtentAttr()

        face, points, extent = mesh("/Root/Face", frames[0], faces)
        for t in range(T):
            points.Set(Vt.Vec3fArray.FromNumpy(frames[t].astype(np.float32)), Usd.TimeCode(t))
            extent.Set(Vt.Vec3fArray([Gf.Vec3f(*frames[t].min(0)), Gf.Vec3f(*frames[t].max(0))]), Usd.TimeCode(t))
        if jaw is not None:
            xf = UsdGeom.Xform.Define(stage, "/Root/Mandible")
            op = xf.AddTransformOp()
            for t in range(T):  # USD multiplies row vectors: the transpose of a column-vector transform
                op.Set(Gf.Matrix4d(np.asarray(jaw[t], np.float64).T.tolist()), Usd.TimeCode(t))
            if mandible is not None:
                mv, mf = np.asarray(mandible[0], np.float64), np.asarray(mandible[1], np.int64)
                _, mp, me = mesh("/Root/Mandible/Bone", mv, mf)
                mp.Set(Vt.Vec3fArray.FromNumpy(mv.astype(np.float32)))
                me.Set(Vt.Vec3fArray([Gf.Vec3f(*mv.min(0)), Gf.Vec3f(*mv.max(0))]))
        stage.GetRootLayer().customLayerData = {"physface": {"units": "mm", "frames": T, "fps": float(fps)}}
        face.GetPrim().SetDocumentation("face surface, points per frame [mm]")
        stage.GetRootLayer().Save()


def read_usd_points(path) -> tuple[np.ndarray, np.ndarray | None, float]:
    """(frames (T,V,3) [mm], mandible transforms (T,4,4) column-vector or None, fps) of :func:`write_usd`'s file."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    start, end = int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode())
    pts = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/Face")).GetPointsAttr()
    frames = np.stack([np.asarray(pts.Get(Usd.TimeCode(t)), np.float64) for t in range(start, end + 1)])
    prim = stage.GetPrimAtPath("/Root/Mandible")
    jaw = None
    if prim:
        xf = UsdGeom.Xformable(prim)
        jaw = np.stack([np.asarray(xf.ComputeLocalToWorldTransform(Usd.TimeCode(t))).T
                        for t in range(start, end + 1)])  # fmt: skip
    return frames, jaw, float(stage.GetTimeCodesPerSecond())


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
