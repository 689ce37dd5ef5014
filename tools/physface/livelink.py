"""iPhone Live Link Face recordings (ARKit blendshape CSVs) as per-frame blendweights of an identity's rig.

The CSV as Live Link Face records it: a header ``Timecode, BlendshapeCount, <52 ARKit weights>, [HeadYaw,
HeadPitch, HeadRoll, LeftEyeYaw, ..., RightEyeRoll]`` and one row per frame, the timecode ``HH:MM:SS:FF.fff``
(FF.fff: the frame within the second at the recording's timecode rate, with its fraction), weights in [0,1].

ARKit names (PascalCase, trailing ``Left``/``Right``) map onto an identity's expression names (the ARKit-like
convention of ICT-FaceKit and ``physface synth``: first letter lower case, ``_L``/``_R`` for the sides) as:
``MouthSmileLeft -> mouthSmile_L``; ``JawLeft``, ``JawRight``, ``MouthLeft``, ``MouthRight`` keep their side in the
name (``jawLeft``); a name without a side (``browInnerUp``, ``cheekPuff``) also drives ``_L`` and ``_R`` variants
where the rig splits it. What the rig lacks is dropped, and rig expressions no column drives stay at 0; both
are listed in the log and the output.
"""

from __future__ import annotations

import gzip
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .io import InputError

log = logging.getLogger("physface.livelink")

HEAD_COLUMNS = ("HeadYaw", "HeadPitch", "HeadRoll")
EYE_COLUMNS = tuple(f"{e}Eye{a}" for e in ("Left", "Right") for a in ("Yaw", "Pitch", "Roll"))
_KEEP_SIDE = {"JawLeft", "JawRight", "MouthLeft", "MouthRight"}


@dataclass
class Recording:
    """A parsed recording: ``weights`` (T,C) in the CSV's column order ``names``, ``time_s`` (T,) from the first
    frame, ``head`` (T,3) yaw, pitch, roll [rad] or None, ``timecode`` (T,) as recorded."""

    names: list[str]
    weights: np.ndarray
    time_s: np.ndarray
    head: np.ndarray | None
    timecode: np.ndarray


def arkit_to_rig_names(arkit: str) -> list[str]:
    """The rig expression names an ARKit column may drive, most specific first: ``MouthSmileLeft ->
    [mouthSmile_L, mouthSmile]`` (the unsided name for a rig without sides: it takes the mean of both columns),
    ``BrowInnerUp -> [browInnerUp, browInnerUp_L, browInnerUp_R]``, ``JawLeft -> [jawLeft]``."""
    base = arkit[:1].lower() + arkit[1:]
    if arkit in _KEEP_SIDE:
        return [base]
    for side, tag in (("Left", "_L"), ("Right", "_R")):
        if base.endswith(side):
            return [base[: -len(side)] + tag, base[: -len(side)]]
    return [base, base + "_L", base + "_R"]


def parse_timecode(codes, rate: float) -> np.ndarray:
    """Seconds (T,) of ``HH:MM:SS:FF[.fff]`` timecodes at ``rate`` frames per second of the FF field."""
    out = np.empty(len(codes))
    for i, c in enumerate(codes):
        parts = str(c).strip().split(":")
        if len(parts) != 4:
            raise ValueError(f"timecode {c!r} is not HH:MM:SS:FF.fff")
        h, m, s, f = (float(p) for p in parts)
        out[i] = 3600 * h + 60 * m + s + f / rate
    return out


def read_recording(path, timecode_rate: float = 60.0) -> Recording:
    """Parse a Live Link Face CSV (plain or ``.gz``); InputError naming the file for anything it cannot use."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt", newline="") as fh:
            lines = [ln.rstrip("\r\n") for ln in fh if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot be read as a text CSV ({exc})") from exc
    if len(lines) < 2:
        raise InputError(path, "holds no frame (a header and at least one row are needed)")
    header = [h.strip() for h in lines[0].split(",")]
    if header[:1] != ["Timecode"]:
        raise InputError(path, f"is not a Live Link Face CSV: the first column is {header[0]!r}, not 'Timecode'")
    skip = {"Timecode", "BlendshapeCount"}
    cols = [i for i, h in enumerate(header) if h not in skip]
    rows, codes = [], []
    for n, ln in enumerate(lines[1:], start=2):
        fields = ln.split(",")
        if len(fields) != len(header):
            raise InputError(path, f"line {n} has {len(fields)} fields, the header {len(header)}")
        try:
            rows.append([float(fields[i]) for i in cols])
        except ValueError as exc:
            raise InputError(path, f"line {n}: {exc}") from exc
        codes.append(fields[0])
    values = np.asarray(rows, np.float64)
    names = [header[i] for i in cols]
    if not np.isfinite(values).all():
        raise InputError(path, "holds NaN or infinite values")
    try:
        t = parse_timecode(codes, timecode_rate)
    except ValueError as exc:
        raise InputError(path, str(exc)) from exc
    if (np.diff(t) < 0).any() and not (np.diff(t) < -43000).all():  # a recording may cross midnight, once
        log.warning("%s: timecodes go backwards at %d frames; frame times kept as recorded", path,
                    int((np.diff(t) < 0).sum()))  # fmt: skip
    t = np.where(t < t[0], t + 86400.0, t) - t[0]
    head = None
    if all(h in names for h in HEAD_COLUMNS):
        head = values[:, [names.index(h) for h in HEAD_COLUMNS]]
    shape = [i for i, h in enumerate(names) if h not in HEAD_COLUMNS and h not in EYE_COLUMNS]
    return Recording(names=[names[i] for i in shape], weights=values[:, shape], time_s=t, head=head,
                     timecode=np.asarray(codes, dtype="<U32"))  # fmt: skip


def to_rig(rec: Recording, expression_names: list[str], path="recording") -> tuple[np.ndarray, list, list]:
    """Blendweights (T,K) in the order of ``expression_names``; the CSV columns dropped (no rig expression) and the
    rig expressions no column drives."""
    index = {n: k for k, n in enumerate(expression_names)}
    W = np.zeros((len(rec.weights), len(expression_names)))
    driven, dropped = set(), []
    sided = {}  # unsided rig name -> the sided columns averaged into it
    for c, name in enumerate(rec.names):
        cand = arkit_to_rig_names(name)
        hit = [n for n in cand if n in index]
        if cand[0] in index:
            hit = [cand[0]]  # the rig has the most specific name itself
        elif name.endswith(("Left", "Right")) and hit:  # a sided column onto the rig's unsided expression
            sided.setdefault(hit[0], []).append(c)
            continue
        if not hit:
            dropped.append(name)
            continue
        for n in hit:
            W[:, index[n]] = rec.weights[:, c]
            driven.add(n)
    for n, cols in sided.items():
        W[:, index[n]] = rec.weights[:, cols].mean(axis=1)
        driven.add(n)
    undriven = [n for n in expression_names if n not in driven]
    if not driven:
        raise InputError(path, f"none of its {len(rec.names)} ARKit columns names an expression of the rig "
                               f"({', '.join(expression_names[:5])}, ...)")  # fmt: skip
    lo, hi = float(W.min()), float(W.max())
    if lo < -0.01 or hi > 1.01:
        log.warning("%s: weights lie in [%.3g, %.3g], beyond [0, 1]", path, lo, hi)
    return W, dropped, undriven


def head_transforms(head: np.ndarray) -> np.ndarray:
    """(T,4,4) head rotations from yaw (about y), pitch (about x), roll (about z) [rad], applied roll, pitch, then
    yaw (``R = R_y(yaw) R_x(pitch) R_z(roll)``), no translation (the CSV has none)."""
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (len(head), 1, 1))
    T[:, :3, :3] = Rotation.from_euler("YXZ", head[:, [0, 1, 2]]).as_matrix()
    return T
