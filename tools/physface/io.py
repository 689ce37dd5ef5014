"""File formats shared by every stage: atomic ``.npz`` writes, checked loads, surface meshes.

Conventions (data_layout.md): millimetres, float64, row-major arrays with one row per item, 0-based indices.
Every ``.npz`` written by a stage carries a ``schema_version`` key and is read with ``allow_pickle=False``.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Iterable, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

import numpy as np

SCHEMA_VERSION = 1

log = logging.getLogger("physface.io")


class InputError(ValueError):
    """Bad input: names the file and the problem in one sentence."""

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)


class _OutputGroup:
    """Outputs committed together (:func:`outputs_together`): temporaries waiting for their rename, and the
    folders made for them (removed again, when left empty, if the group fails)."""

    def __init__(self):
        self.pending: list[tuple[str, Path]] = []
        self.made: list[Path] = []

    def commit(self) -> None:
        for tmp, path in self.pending:
            os.replace(tmp, path)
        self.pending.clear()

    def abort(self) -> None:
        for tmp, _ in self.pending:
            if os.path.exists(tmp):
                os.unlink(tmp)
        self.pending.clear()
        _remove_empty(self.made)


_GROUP: ContextVar[_OutputGroup | None] = ContextVar("physface_output_group", default=None)


@contextmanager
def outputs_together():
    """Every :func:`atomic_path` (and so :func:`save_npz`) inside the block renames its file only when the whole
    block succeeds: a stage's outputs appear together or not at all, and folders made for them are removed again
    when the block fails. Nested blocks join the outer one."""
    if _GROUP.get() is not None:
        yield
        return
    group = _OutputGroup()
    token = _GROUP.set(group)
    try:
        yield
    except BaseException:
        group.abort()
        raise
    finally:
        _GROUP.reset(token)
    group.commit()


def _file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give a new file under the current umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def existing_ancestor(path: Path) -> Path:
    """``path`` itself if it exists, else the nearest existing folder (or file) above it."""
    path = Path(path)
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _make_folder(folder: Path, target: Path) -> list[Path]:
    """Make ``folder`` (and its parents); the folders made, outermost first. InputError naming ``target``."""
    top = existing_ancestor(folder)
    missing = [f for f in (folder, *folder.parents) if top in f.parents]  # the folders below top, innermost first
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(target, f"cannot create its folder {folder} ({exc.strerror or exc})") from exc
    return missing[::-1]


def _remove_empty(folders: list[Path]) -> None:
    for f in reversed(folders):
        try:
            f.rmdir()
        except OSError:
            pass


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None, alone: bool = False):
    """Yield a temporary path next to ``path``; rename it onto ``path`` only if the block succeeds (inside
    :func:`outputs_together`, only when that whole block succeeds, unless ``alone``: a checkpoint must land at
    once).

    A failure leaves neither a partial file nor the temporary behind, nor a folder made for it. The file gets the
    mode of an ordinary new file (the umask applies). A folder that cannot be made or written is an InputError
    naming ``path``.
    """
    path = Path(path)
    group = None if alone else _GROUP.get()
    made = _make_folder(path.parent, path)
    if group is not None:
        group.made += made
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix or path.suffix)
    except OSError as exc:
        if group is None:
            _remove_empty(made)
        raise InputError(path, f"cannot write in its folder ({exc.strerror or exc})") from exc
    os.close(fd)
    os.chmod(tmp, _file_mode())
    try:
        yield Path(tmp)
        if group is None:
            os.replace(tmp, path)
        else:
            group.pending.append((tmp, path))
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if group is None:
            _remove_empty(made)
        raise


def save_npz(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` (plus ``schema_version``) to ``path`` atomically, uncompressed."""
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in payload.items():
        if v.dtype == object:
            raise TypeError(f"array {k!r} has dtype object; npz files between stages hold plain arrays only")
    payload.setdefault("schema_version", np.int64(SCHEMA_VERSION))
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **payload)


def load_npz(path: str | os.PathLike, required: Iterable[str] = ()) -> dict[str, np.ndarray]:
    """Load an ``.npz`` into a dict, checking that the file exists and holds the ``required`` keys."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile.BadZipFile, ValueError, OSError ...
        raise InputError(path, f"not a readable .npz file ({exc})") from exc
    missing = [k for k in required if k not in data]
    if missing:
        raise InputError(path, f"missing key(s) {', '.join(missing)}")
    return data


def load_json(path: str | os.PathLike, required: Iterable[str] = (), what: str = "JSON file") -> dict:
    """Load a JSON object, checking that the file exists, parses and holds the ``required`` keys."""
    import json

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not a readable {what} ({exc})") from exc
    if not isinstance(data, dict):
        raise InputError(path, f"not a {what} (expected a JSON object)")
    missing = [k for k in required if k not in data]
    if missing:
        raise InputError(path, f"not a {what}: missing key(s) {', '.join(missing)}")
    return data


SCALE_MISMATCH = 3.0
"""Two point sets of one face whose spreads differ by more than this factor are in different units (mm vs cm)."""


def rms_spread(P: np.ndarray) -> float | None:
    """RMS distance of the finite points P (..., 3) from their centroid; None for no points or not 3-vectors."""
    P = np.asarray(P, np.float64)
    if P.size == 0 or P.shape[-1] != 3:
        return None
    P = P.reshape(-1, 3)
    P = P[np.isfinite(P).all(1)]  # NaN and shape errors are the stages' own checks
    return float(np.sqrt(((P - P.mean(0)) ** 2).sum(1).mean())) if len(P) else None


def check_same_scale(path, points: np.ndarray, ref_path, ref: np.ndarray, what: str = "the face") -> None:
    """InputError naming ``path`` when ``points`` (..., 3) and ``ref`` (..., 3) differ in spread (RMS distance from
    their centroid, :func:`rms_spread`) by more than :data:`SCALE_MISMATCH`: millimetres and centimetres mixed."""
    a, b = rms_spread(points), rms_spread(ref)
    if a is None or b is None or b == 0:
        return
    if not (b / SCALE_MISMATCH <= a <= b * SCALE_MISMATCH):
        raise InputError(path, f"{what} spans {a:.3g} (RMS from its centre) against {b:.3g} in {ref_path}: "
                               f"{a / b:.3g}x the size; every input is in millimetres (cm or m given?)")  # fmt: skip


def load_surface(path: str | os.PathLike, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle surface from OBJ, PLY, OFF, STL or ``.npz`` (keys ``vertices``, ``faces``).

    Polygons are triangulated; vertex order is the file's own (OBJ ``v`` lines, never split at UV seams).

    Returns
    -------
    V : (V,3) float64, vertex positions [mm] (file units times ``scale``)
    F : (F,3) int64, triangle vertex indices
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    ext = path.suffix.lower()
    if ext == ".npz":
        data = load_npz(path, required=("vertices", "faces"))
        V, F = data["vertices"], data["faces"]
    elif ext in (".obj", ".ply", ".off", ".stl"):
        import igl

        try:
            V, F = igl.read_triangle_mesh(str(path))[:2]
        except Exception as exc:
            raise InputError(path, f"cannot be read as a mesh ({exc})") from exc
    else:
        raise InputError(path, f"unsupported mesh format {ext!r} (expected .obj, .ply, .off, .stl or .npz)")
    V = np.ascontiguousarray(V, dtype=np.float64) * float(scale)
    F = np.ascontiguousarray(F, dtype=np.int64)
    check_surface(path, V, F)
    n_bad = non_manifold_edges(F)
    if n_bad:
        log.warning("%s: %d non-manifold edges (shared by more than two triangles): inside/outside and the lip "
                    "contact surface may be wrong there", path, n_bad)  # fmt: skip
    return V, F


def non_manifold_edges(F: np.ndarray) -> int:
    """The number of edges of the triangles F (m,3) shared by more than two of them."""
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(E, axis=0, return_counts=True)
    return int((counts > 2).sum())


def check_surface(path, V: np.ndarray, F: np.ndarray) -> None:
    """Raise :class:`InputError` unless ``V`` (n,3) finite and ``F`` (m,3) a valid, non-empty triangle list."""
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise InputError(path, f"expected vertices (n,3) and triangles (m,3), got {V.shape} and {F.shape}")
    if len(V) == 0 or len(F) == 0:
        raise InputError(path, "the mesh is empty")
    if not np.isfinite(V).all():
        bad = int((~np.isfinite(V)).any(axis=1).sum())
        raise InputError(path, f"{bad} vertices have NaN or infinite coordinates")
    if F.min() < 0 or F.max() >= len(V):
        raise InputError(path, f"triangle indices out of range [0, {len(V)})")


def save_surface(path: str | os.PathLike, V: np.ndarray, F: np.ndarray) -> None:
    """Write a triangle surface atomically: ``.npz`` (``vertices``, ``faces``) or OBJ/PLY via libigl."""
    path = Path(path)
    if path.suffix.lower() == ".npz":
        save_npz(path, {"vertices": np.asarray(V, np.float64), "faces": np.asarray(F, np.int64)})
        return
    import igl

    with atomic_path(path) as tmp:
        igl.write_triangle_mesh(str(tmp), np.asarray(V, np.float64), np.asarray(F, np.int64))
