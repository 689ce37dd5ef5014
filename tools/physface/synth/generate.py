"""``physface synth``: one synthetic identity's capture and its ground truth (method.md sections 1 and 6).

Pipeline for identity ``name`` (everything deterministic in ``(seed, name)``):

1. the canonical template (:mod:`.template`, or an ICT-FaceKit head: :mod:`.ict_template`), deformed by the
   identity's ``psi`` (:mod:`.identity`);
2. a lattice voxelized from the identity's neutral meshes (``sim_spacing_mm``), the muscle fields warped into
   its material space at the lattice's Gauss points (Eq. 3 of the paper: ``A_id(x) = R^T A(psi^-1(x)) R``);
3. blendweights -> activations and jaw motion through the identity's style (:mod:`.physics`): the K static
   expressions ``b = e_k``, and performance sequences (smooth sparse random curves) split into train and test;
4. every frame solved with the project's own quasi-static shape-targeting simulator (``physface.sim``), frames
   batched and warm-started from the previous batch; the face is the embedded surface of the solved nodes;
5. capture noise (Gaussian, ``noise_mm``) and, on a few frames, the lower lip pushed up into the upper lip
   (``interpenetration_depth_mm``); the noise-free faces and every generating parameter go to ``truth/``,
   plus style-transfer and retargeting truth for the configured pairs (on the first ``pair_frames`` test frames).

Output layout: data_layout.md ("The capture format"); the truth files are listed in :data:`TRUTH_FILES`. An
identity is made whole or in two parts (:data:`PARTS`, :func:`part_files`): what the training reads, and the test
frames with the cross-identity truth on them, which only evaluation reads (the workflow makes them beside the
training).
"""

from __future__ import annotations

import logging
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from ..config import build_config
from ..io import atomic_path, save_npz
from . import physics as ph
from .identity import IdentityParams, identity_meshes, jaw_frame, psi_inverse, psi_jacobian, rng_for
from .identity import sample_identity as _sample_identity
from .template import Template, build_template

log = logging.getLogger("physface.synth")

CAPTURE_FILES = ("face.npz", "skull.npz", "mandible.npz", "template.npz", "meta.npz", "expressions.npz",
                 "train.npz", "test.npz", "contact_sheet.png")  # fmt: skip
TRUTH_FILES = ("identity.npz", "style.npz", "muscles.npz", "hexmesh.npz", "expressions.npz", "train.npz",
               "test.npz", "transfer.npz", "retarget.npz")  # fmt: skip
# what each part of an identity writes (generate_identity's ``part``): "train" everything the training reads and
# its truth, "test" the test frames and the cross-identity truth on them (read by evaluation only), "all" both
TEST_PART_FILES = {"capture": ("test.npz",), "truth": ("test.npz", "transfer.npz", "retarget.npz")}
PARTS = ("all", "train", "test")


def part_files(part: str) -> dict[str, tuple[str, ...]]:
    """{"capture": file names, "truth": file names} that ``part`` (one of :data:`PARTS`) writes."""
    if part not in PARTS:
        raise ValueError(f"unknown part {part!r}: one of {PARTS}")
    every = {"capture": CAPTURE_FILES, "truth": TRUTH_FILES}
    if part == "all":
        return every
    test = {k: tuple(f for f in v if f in TEST_PART_FILES[k]) for k, v in every.items()}
    if part == "test":
        return test
    return {k: tuple(f for f in v if f not in test[k]) for k, v in every.items()}


def _default_identities():
    return {"train": [f"id{i}" for i in range(6)], "heldout": ["id6", "id7"]}


def _default_pairs():
    return [["id0", "id1"], ["id1", "id0"]]


TEMPLATE_SOURCES = ("procedural", "ict")


@dataclass(frozen=True)
class TemplateConfig:
    """The generator's canonical template (``synth.template``): the procedural mask or an ICT-FaceKit head."""

    source: str = "procedural"
    """procedural (:mod:`.template`, built from face_vertices, bone_vertices, lip_gap_mm, contour_grid_mm) or ict
    (an ICT-FaceKit identity's head with ArtiSynth's bones fitted into it, as ``physface import-ict`` makes it)."""
    facekit: str = ""
    """ict: ICT-FaceKit's FaceXModel folder."""
    bones: str = ""
    """ict: the ArtiSynth jaw bones folder (maxilla.obj, cranium.obj, jaw.obj, coarse_alignment_to_ict.json)."""
    coefficients: str | tuple = ()
    """ict: the FaceKit identity's coefficients, a JSON file (identity_coefficients, as the FaceKit's sample) or
    a list (empty: the generic head), as ``imported.*.coefficients`` takes them."""
    rest_jaw_open: float = 0.15
    """ict: weight of the FaceKit's jawOpen in the rest pose, in [0, 1): the lips parted (closed FaceKit lips touch,
    and the truth lattice glues touching lips: at 10 mm the upper lip's middle then follows a 14 degree jaw opening
    by 23 mm, against 4 mm at 0.15)."""

    def __post_init__(self):
        if self.source not in TEMPLATE_SOURCES:
            raise ValueError(f"template.source must be one of {', '.join(TEMPLATE_SOURCES)}, got {self.source!r}")
        c = self.coefficients
        if isinstance(c, (list, tuple)):
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in c):
                raise ValueError(f"template.coefficients must be a file name or a list of numbers, got {c!r}")
            object.__setattr__(self, "coefficients", tuple(float(x) for x in c))
        elif not isinstance(c, str) or not c:
            raise ValueError(f"template.coefficients must be a file name or a list of numbers, got {c!r}")
        r = self.rest_jaw_open
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0.0 <= r < 1.0:
            raise ValueError(f"template.rest_jaw_open must be a number in [0, 1), got {r!r}")
        if self.source == "ict":
            for key in ("facekit", "bones"):
                if not isinstance(getattr(self, key), str) or not getattr(self, key):
                    raise ValueError(f"template.{key} must name a folder when template.source is ict")

    @classmethod
    def from_dict(cls, d: dict | None) -> TemplateConfig:
        return build_config(cls, d, "synth.template")


def _default_template():
    return {"source": "procedural"}


@dataclass(frozen=True)
class SynthConfig:
    """Settings of the synthetic-identity generator (the ``synth`` section of config.yaml)."""

    seed: int = 0
    """Master seed: every random choice derives from (seed, identity name, purpose)."""
    n_expressions: int = 20
    """K, the number of blendweights / static expressions (ARKit-like names, numbered beyond 20)."""
    identities: dict = field(default_factory=_default_identities)
    """Identity names: {"train": [...], "heldout": [...]}; names are unique strings like "id0"."""
    n_train_frames: int = 300
    """Performance frames per identity for training."""
    n_test_frames: int = 100
    """Held-out performance frames per identity."""
    sequence_frames: int = 100
    """Frames per performance sequence (the last sequence of a split may be shorter)."""
    fps: float = 30.0
    """Frame rate of the performance sequences [1/s]."""
    events_per_second: float = 5.0
    """Expression events (smooth bumps of one blendweight, peak 0.6-1) started per second of performance (several
    overlap at a time)."""
    event_seconds: float = 1.0
    """Mean duration of an expression event [s] (uniform in [0.5, 1.5] times this)."""
    noise_mm: float = 0.05
    """Standard deviation of the Gaussian capture noise per vertex coordinate [mm]."""
    interpenetration_fraction: float = 0.05
    """Fraction of performance frames whose lower lip is pushed into the upper lip."""
    interpenetration_depth_mm: float = 0.8
    """How far those lower-lip vertices are pushed up [mm] (at the mouth's centre, tapering to its corners)."""
    face_vertices: int = 3000
    """About this many face-surface vertices in the template (bones: bone_vertices each)."""
    bone_vertices: int = 800
    """About this many vertices per bone (skull, mandible) in the template."""
    lip_gap_mm: float = 0.7
    """Thickness of the mouth slit at rest [mm]; keep it below sim_spacing_mm."""
    contour_grid_mm: float = 1.5
    """Step of the grid the template surfaces are contoured on [mm] (the mouth band is refined in y)."""
    sim_spacing_mm: float = 6.5
    """Lattice spacing of the ground-truth simulation [mm]."""
    voxel_subsamples: int = 4
    """Samples per cell and axis of the ground-truth voxelization (VoxelizeConfig.subsamples)."""
    rtol: float = 1e-6
    """Forward stop of the ground-truth solves (SimConfig.rtol)."""
    max_iter: int = 2000
    """Iteration cap of the ground-truth solves (SimConfig.max_iter)."""
    anderson: int = 10
    """Anderson history of the ground-truth solves (SimConfig.anderson)."""
    attachment_weight: float = 100.0
    """Bone attachment stiffness of the ground-truth solves (SimConfig.attachment_weight)."""
    batch: int = 2
    """Frames solved together (warm-started from the previous batch's solutions, extrapolated in time)."""
    identity_scale: float = 1.0
    """Multiplies every amplitude of the identity deformations (0: every identity is the template)."""
    style_strength: float = 1.0
    """Multiplies every per-identity style perturbation (0: every identity has the shared base style)."""
    activation_max: float = 1.0
    """Saturation of the muscle activations (a = a_max tanh(u / a_max))."""
    jaw_angle_max: float = 0.3
    """Saturation of the jaw opening angle [rad]."""
    protrusion_max_mm: float = 3.0
    """Saturation of the jaw protrusion [mm]."""
    muscle_radius_mm: float = 9.0
    """Radius of the muscles' Gaussian tube support [mm]."""
    muscle_depth_mm: float = 4.0
    """Depth of the muscle lines under the skin [mm]."""
    transfer_pairs: list = field(default_factory=_default_pairs)
    """[target, source] pairs: the target's geometry performing the source's style on the target's test curves."""
    retarget_pairs: list = field(default_factory=_default_pairs)
    """[target, source] pairs: the target's geometry and style driven by the source's test blendweights."""
    pair_frames: int = 50
    """Test frames with transfer/retarget truth: the first min(pair_frames, n_test_frames) of the test curves."""
    contact_sheet: bool = True
    """Render the K expressions to capture/contact_sheet.png (off-screen pyvista); false: a 1x1 placeholder."""
    contact: dict | None = field(default_factory=dict)
    """IPC contact at the lips of the ground truth (:class:`physface.contact.ContactConfig` fields; {}: its
    defaults; null: none): a frame whose contact-free equilibrium makes the lip region intersect itself is solved
    again with the barrier, so that no truth face interpenetrates, as no real one does (the capture's pushed lips
    are then the only interpenetration, the tracking artefact contact should undo)."""
    template: TemplateConfig | dict = field(default_factory=_default_template)
    """The canonical template (:class:`TemplateConfig` as a mapping): {source: procedural} (default) or {source:
    ict, facekit: DIR, bones: DIR, coefficients: FILE or [...]}; becomes a TemplateConfig."""

    def __post_init__(self):
        if not isinstance(self.template, TemplateConfig):
            if not isinstance(self.template, dict):
                raise ValueError(f"template must be a mapping with a source, got {self.template!r}")
            object.__setattr__(self, "template", TemplateConfig.from_dict(self.template))

        def integer(name, lo):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"{name} must be an integer, got {v!r}")
            if v < lo:
                raise ValueError(f"{name} must be >= {lo}, got {v}")

        def number(name, lo=None, gt=None, hi=None):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
            if lo is not None and v < lo:
                raise ValueError(f"{name} must be >= {lo}, got {v}")
            if gt is not None and not v > gt:
                raise ValueError(f"{name} must be > {gt}, got {v}")
            if hi is not None and v > hi:
                raise ValueError(f"{name} must be <= {hi}, got {v}")

        integer("seed", 0)
        integer("n_expressions", 1)
        integer("n_train_frames", 1)
        integer("n_test_frames", 1)
        integer("sequence_frames", 1)
        integer("face_vertices", 100)
        integer("bone_vertices", 50)
        integer("voxel_subsamples", 1)
        integer("max_iter", 1)
        integer("anderson", 0)
        integer("batch", 1)
        integer("pair_frames", 1)
        number("fps", gt=0)
        number("events_per_second", lo=0)
        number("event_seconds", gt=0)
        number("noise_mm", lo=0)
        number("interpenetration_fraction", lo=0, hi=1)
        number("interpenetration_depth_mm", lo=0)
        number("lip_gap_mm", gt=0)
        number("contour_grid_mm", gt=0)
        number("sim_spacing_mm", gt=0)
        number("rtol", gt=0)
        number("attachment_weight", gt=0)
        number("identity_scale", lo=0)
        number("style_strength", lo=0)
        number("activation_max", gt=0)
        number("jaw_angle_max", gt=0)
        number("protrusion_max_mm", gt=0)
        number("muscle_radius_mm", gt=0)
        number("muscle_depth_mm", lo=0)
        if not self.lip_gap_mm < self.sim_spacing_mm:
            raise ValueError(
                f"lip_gap_mm ({self.lip_gap_mm}) must be smaller than sim_spacing_mm ({self.sim_spacing_mm})"
            )
        if not isinstance(self.contact_sheet, bool):
            raise ValueError(f"contact_sheet must be true or false, got {self.contact_sheet!r}")
        if self.contact is not None:
            if not isinstance(self.contact, dict):
                raise ValueError(f"contact must be a mapping of contact settings or null, got {self.contact!r}")
            self.contact_config()  # its own checks
        ids = self.identities
        if not isinstance(ids, dict) or set(ids) != {"train", "heldout"}:
            raise ValueError(f"identities must be an object with exactly the keys train and heldout, got {ids!r}")
        names = []
        for k in ("train", "heldout"):
            if not isinstance(ids[k], (list, tuple)) or not all(isinstance(n, str) and n for n in ids[k]):
                raise ValueError(f"identities.{k} must be a list of non-empty names, got {ids[k]!r}")
            names += list(ids[k])
        if len(set(names)) != len(names):
            raise ValueError(f"identities holds a name twice: {names}")
        if not ids["train"]:
            raise ValueError("identities.train must name at least one identity")
        for key in ("transfer_pairs", "retarget_pairs"):
            pairs = getattr(self, key)
            if not isinstance(pairs, (list, tuple)):
                raise ValueError(f"{key} must be a list of [target, source] pairs, got {pairs!r}")
            for p in pairs:
                if not isinstance(p, (list, tuple)) or len(p) != 2 or any(n not in names for n in p):
                    raise ValueError(f"{key}: {p!r} is not a [target, source] pair of known identities ({names})")

    @classmethod
    def from_dict(cls, d: dict | None) -> SynthConfig:
        """Build from a mapping of field names (the stage's JSON); unknown keys are refused with ValueError."""
        return build_config(cls, d, "synth")

    @property
    def all_identities(self) -> list[str]:
        return list(self.identities["train"]) + list(self.identities["heldout"])

    def sim_config(self):
        from ..sim import SimConfig

        return SimConfig(rtol=self.rtol, max_iter=self.max_iter, anderson=self.anderson,
                         attachment_weight=self.attachment_weight)  # fmt: skip

    def contact_config(self):
        """The truth's ContactConfig (None: contact-free truth)."""
        from ..contact import ContactConfig

        return None if self.contact is None else ContactConfig.from_dict(self.contact)

    def build_template(self) -> Template:
        """The canonical template of :attr:`template` (cached per process)."""
        t = self.template
        if t.source == "ict":
            from .ict_template import build_ict_template

            return build_ict_template(t.facekit, t.bones, t.coefficients, float(t.rest_jaw_open))
        return build_template(
            self.face_vertices, self.bone_vertices, float(self.lip_gap_mm), float(self.contour_grid_mm)
        )


# ------------------------------------------------------------------------------------------ deterministic pieces


def sample_identity(config: SynthConfig, name: str) -> IdentityParams:
    """Identity ``name``'s deformation psi of the config's template (deterministic in config.seed and name)."""
    return _sample_identity(config.seed, name, scale=config.identity_scale, template=config.build_template())


def sample_style(config: SynthConfig, name: str) -> ph.StyleParams:
    """Identity ``name``'s style map (deterministic in config.seed and name: no file needed)."""
    return ph.sample_style(config.seed, name, config.n_expressions, strength=config.style_strength,
                           a_max=config.activation_max, angle_max=config.jaw_angle_max,
                           protrusion_max=config.protrusion_max_mm)  # fmt: skip


def sample_curves(config: SynthConfig, name: str, split: str) -> tuple[np.ndarray, np.ndarray]:
    """Blendweight curves of identity ``name``'s ``split`` ("train" or "test"): (b (T,K) in [0,1], sequence (T,)).

    Each sequence is a sum of smooth raised-cosine bumps of random expressions (a few active at a time),
    clipped to [0,1]; deterministic in (seed, name, split).
    """
    T = config.n_train_frames if split == "train" else config.n_test_frames
    K, L, fps = config.n_expressions, config.sequence_frames, float(config.fps)
    rng = rng_for(config.seed, "curves", name, split)
    b = np.zeros((T, K))
    seq = np.arange(T) // L
    for s in range(int(seq.max()) + 1):
        idx = np.flatnonzero(seq == s)
        t = np.arange(len(idx)) / fps
        dur = len(idx) / fps
        n_ev = max(1, rng.poisson(config.events_per_second * (dur + config.event_seconds)))
        for _ in range(n_ev):
            k = rng.integers(K)
            w = config.event_seconds * rng.uniform(0.5, 1.5)
            c = rng.uniform(-0.3 * w, dur + 0.3 * w)
            amp = rng.uniform(0.6, 1.0)
            ph_ = np.clip((t - c) / w + 0.5, 0.0, 1.0)
            b[idx, k] += amp * 0.5 * (1.0 - np.cos(2 * np.pi * ph_))
    b[b < 1e-3] = 0.0  # the tails of the bumps: exactly inactive (see physics.ACTIVATION_EPS)
    return np.clip(b, 0.0, 1.0), seq.astype(np.int64)


# ------------------------------------------------------------------------------------------ simulation


@dataclass
class IdentityPhysics:
    """An identity's lattice, simulator and warped muscle fields: solves frames given activations and jaw motion."""

    name: str
    params: IdentityParams
    meshes: dict
    hexmesh: object
    embedding: object
    frame: np.ndarray  # (4,4) jaw frame
    G: np.ndarray  # (M, H*8, 3, 3) warped fibre exponents
    sim_config: object
    report: object
    batch: int
    lip_mask: np.ndarray | None = None  # (V,) bool, the template's; with contact: the barrier's region
    contact: object = None  # ContactConfig of the truth's lips, or None
    _sim: object = None
    _solver: object = None
    _targets: object = None
    _inputs: object = None
    _Wf: object = None

    def solve(self, act: np.ndarray, jaw: np.ndarray, sequence: np.ndarray | None = None, progress: bool = False,
              desc: str = "synth") -> tuple[np.ndarray, dict]:  # fmt: skip
        """Face surfaces (T,V,3) [mm] of frames with activations act (T,M) and mandible transforms jaw (T,4,4).

        Frames with the same ``sequence`` label are warm-started from the previous batch (None: each from rest).
        With ``contact``, a frame whose contact-free equilibrium makes the lip proxy intersect itself is solved
        again with IPC (from the collision-free part of the way from rest to it). The info holds ``iterations``
        (T,) PD iterations, ``contact`` (T,) bool the frames solved with IPC and ``contact_unconverged`` (T,) bool
        those of them that missed the contact tolerance (kept, with a warning).
        """
        from ..simulate import SimulationInputs, build_simulator

        T, H = len(act), self.hexmesh.n_hexes
        if self._sim is None:  # one factorization per identity; the bone targets as physface.simulate makes them
            self._inputs = SimulationInputs(self.hexmesh, np.zeros((0, H, 8, 3, 3)), self.embedding, jaw=jaw)
            self._sim, self._targets = build_simulator(self._inputs, self.sim_config)
            self._Wf = self.embedding["face"].matrix(self.hexmesh.hexes, self.hexmesh.n_nodes)
            if self.contact is not None:
                from ..contact import ContactSolver

                self._solver = ContactSolver.for_lips(self._sim, self._Wf, self.meshes["face"][1], self.lip_mask,
                                                      self.contact)  # fmt: skip
        self._inputs.jaw = np.asarray(jaw, np.float64)  # read by the targets closure
        sim = self._sim
        faces = np.empty((T, self._Wf.shape[0], 3))
        its = np.zeros(T, np.int64)
        in_contact, unconverged = np.zeros(T, bool), np.zeros(T, bool)
        last_contact: tuple | None = None  # (frame, nodes) of the last frame solved with contact
        seq = np.arange(T) if sequence is None else np.asarray(sequence)
        batches = []
        for s in np.unique(seq):
            idx = np.flatnonzero(seq == s)
            batches += [idx[i : i + self.batch] for i in range(0, len(idx), self.batch)]
        rigid = np.asarray(jaw)[:, :3, :] - np.eye(4)[None, :3, :]
        drive = np.concatenate([np.asarray(act), 3.0 * rigid[:, :, :3].reshape(T, -1), 0.1 * rigid[:, :, 3]], axis=1)
        rest_face = self._Wf @ self.hexmesh.nodes
        idle = ~drive.any(axis=1)  # no drive at all: exactly the rest shape (A = I, bones at rest)
        faces[idle] = rest_face
        hist: list = []  # the last two solved frames of the current sequence: (frame index, nodes (N,3))
        for frames in tqdm(batches, desc=desc, unit="batch", disable=not progress, leave=False):
            if hist and (sequence is None or seq[hist[-1][0]] != seq[frames[0]]):
                hist = []
            frames = frames[~idle[frames]]
            if not len(frames):
                hist = []
                continue
            A = ph.actuation(act[frames], self.G).reshape(len(frames), H, 8, 3, 3)
            x0 = None
            if hist:
                # warm start: the last solution, extrapolated linearly in the frame index when the one before is
                # its neighbour (smooth curves); a frame whose drive is nearer rest than the last frame's starts
                # from rest (its residual is measured against its own, small, rest gradient)
                (l, xl), steps = hist[-1], torch.as_tensor((frames - hist[-1][0]).astype(np.float64))
                x0 = xl.expand(len(frames), -1, -1).clone()
                if len(hist) == 2 and hist[0][0] == l - 1:
                    x0 += steps[:, None, None] * (xl - hist[0][1])
                far = np.linalg.norm(drive[frames] - drive[l], axis=1) >= np.linalg.norm(drive[frames], axis=1)
                if far.any():
                    x0[torch.as_tensor(far)] = sim.rest
            x, info, _ = sim.forward(A, self._targets(frames), x0=x0)
            xs = x.numpy().copy()  # the frames' nodes; the warm starts stay on the contact-free equilibria
            if self._solver is not None:
                for i, f in enumerate(frames):
                    if self._solver.has_intersections(xs[i]):
                        # from the previous frame's contact solution when it is this sequence's last frame
                        # (contact frames come in runs), else from rest
                        near = last_contact is not None and last_contact[0] == f - 1 and seq[f - 1] == seq[f]
                        start = last_contact[1] if near else self.hexmesh.nodes
                        xs[i], in_contact[f], unconverged[f] = self._contact_solve(A[i : i + 1], f, xs[i], start)
                        last_contact = (int(f), xs[i])
            faces[frames] = np.stack([self._Wf @ xn for xn in xs])
            its[frames] = info.iterations
            if sequence is not None:
                hist = (hist + [(int(f), x[i]) for i, f in enumerate(frames)])[-2:]
        if unconverged.any():
            log.warning("%s: %d of %d frames solved with contact missed its tolerance (kept): %s", desc,
                        int(unconverged.sum()), int(in_contact.sum()),
                        np.flatnonzero(unconverged).tolist())  # fmt: skip
        return faces, {"iterations": its, "contact": in_contact, "contact_unconverged": unconverged}

    def _contact_solve(self, A: np.ndarray, frame: int, x_free: np.ndarray,
                       origin: np.ndarray) -> tuple[np.ndarray, bool, bool]:  # fmt: skip
        """Frame ``frame`` with IPC at the lips, started on the way from the collision-free ``origin`` (N,3) to
        its contact-free equilibrium ``x_free`` (N,3): (nodes, True, unconverged). The next frames warm-start from
        ``x_free``, as without contact, so that a contact frame leaves the others' equilibria as they are (the
        energy has more than one minimum where the lips move far: a start beside the barrier's solution can end
        in another one)."""
        solver = self._solver
        start = solver.toward(origin, x_free)
        x, stats = solver.solve(torch.as_tensor(A), self._targets(np.array([frame])), start)
        return x, True, not stats.converged


def identity_physics(config: SynthConfig, name: str) -> IdentityPhysics:
    """Voxelize identity ``name``'s neutral meshes and warp the canonical muscle fields onto its Gauss points."""
    from ..voxelize import VoxelizeConfig, voxelize

    tpl = config.build_template()
    params = sample_identity(config, name)
    meshes = identity_meshes(params, tpl)
    vcfg = VoxelizeConfig(spacing_mm=float(config.sim_spacing_mm), subsamples=int(config.voxel_subsamples))
    hexmesh, emb, report = voxelize(meshes["face"], meshes["skull"], meshes["mandible"], vcfg)
    muscles = ph.build_muscles(tpl, config.muscle_depth_mm, config.muscle_radius_mm)
    xq = hexmesh.gauss_points().reshape(-1, 3)
    Xq = psi_inverse(params, xq)
    # d psi^-1 / dx = (d psi / dX)^-1 at X = psi^-1(x); R its polar rotation; d' = R^T d
    R = ph.polar_rotation(np.linalg.inv(psi_jacobian(params, Xq)))
    w, d = muscles.support(Xq)
    d_id = np.einsum("nji,mnj->mni", R, d)
    G = ph.fibre_exponents(w, d_id)
    frame = jaw_frame(params, tpl.jaw_origin, tpl.jaw_axis)
    return IdentityPhysics(name, params, meshes, hexmesh, emb, frame, G, config.sim_config(), report,
                           int(config.batch), tpl.lip_mask.copy(), config.contact_config())  # fmt: skip


# ------------------------------------------------------------------------------------------ the whole identity


@dataclass
class SynthOutput:
    """All arrays of one identity: capture files and truth files by file name, plus the contact-sheet image."""

    capture: dict = field(default_factory=dict)
    truth: dict = field(default_factory=dict)
    sheet: np.ndarray | None = None  # (h,w,3) uint8
    stats: dict = field(default_factory=dict)
    part: str = "all"  # generate_identity's: "test" writes no contact sheet

    def write(self, capture_dir, truth_dir) -> list[Path]:
        """Write every file (temporary names first, all renamed at the end); returns the written paths."""
        capture_dir, truth_dir = Path(capture_dir), Path(truth_dir)
        written = []
        with ExitStack() as stack:
            for folder, files in ((capture_dir, self.capture), (truth_dir, self.truth)):
                for fname, arrays in files.items():
                    path = folder / fname
                    tmp = stack.enter_context(atomic_path(path, suffix=".npz"))
                    save_npz(tmp, arrays)
                    written.append(path)
            if "contact_sheet.png" in part_files(self.part)["capture"]:
                path = capture_dir / "contact_sheet.png"
                tmp = stack.enter_context(atomic_path(path, suffix=".png"))
                _write_png(tmp, self.sheet if self.sheet is not None else np.zeros((1, 1, 3), np.uint8))
                written.append(path)
        return written


def _write_png(path, img: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(np.ascontiguousarray(img, dtype=np.uint8)).save(str(path), format="PNG")


def _interpenetrate(face, tpl: Template, frame: np.ndarray, frames: np.ndarray, depth: float) -> np.ndarray:
    """Push the lower-lip vertices of ``frames`` up (the jaw frame's y) by ``depth`` [mm], tapering to the corners."""
    out = face.copy()
    low = np.flatnonzero(tpl.lower_lip)
    xr = np.clip(np.abs(tpl.face_vertices[low, 0] - tpl.ring_centre[0]) / (tpl.mouth_half_width + 3.0), 0.0, 1.0)
    taper = 0.5 * (1.0 + np.cos(np.pi * xr))
    up = frame[:3, 1]
    out[np.ix_(frames, low)] += depth * taper[None, :, None] * up
    return out


def _capture_noise(config: SynthConfig, rng: np.random.Generator, n_frames: int, n_vertices: int):
    """One split's draws from the identity's capture-noise stream, in stream order: (frames whose lower lip is
    pushed up (T,) bool, Gaussian noise (T,V,3) [mm])."""
    pen = np.zeros(n_frames, bool)
    n_pen = int(round(config.interpenetration_fraction * n_frames))
    if n_pen and config.interpenetration_depth_mm > 0:
        pen[rng.choice(n_frames, size=n_pen, replace=False)] = True
    return pen, config.noise_mm * rng.standard_normal((n_frames, n_vertices, 3))


def generate_identity(config: SynthConfig, name: str, progress: bool = False, part: str = "all") -> SynthOutput:
    """Identity ``name`` (one of config.identities): capture, truth and contact sheet.

    ``part`` (:data:`PARTS`, files by :func:`part_files`): "train" makes everything but the test frames and the
    cross-identity truth on them, "test" those alone, "all" both. The parts are the same arrays as "all" (to the
    contact solve's repeatability): the test split's capture noise continues the identity's one noise stream
    after the train split's draws, which "test" replays without simulating the train frames."""
    if name not in config.all_identities:
        raise ValueError(f"unknown identity {name!r}: the synth config names {config.all_identities}")
    files = part_files(part)
    want = {"train": part != "test", "test": part != "train"}
    t0, c0 = time.perf_counter(), time.process_time()
    torch_threads = torch.get_num_threads()
    tpl = config.build_template()
    t_tpl = time.perf_counter() - t0
    phys = identity_physics(config, name)
    t_vox = time.perf_counter() - t0 - t_tpl
    log.info("%s: lattice %d hexes, %d nodes (%d virtual copies) at %.2f mm", name, phys.hexmesh.n_hexes,
             phys.hexmesh.n_nodes, phys.report.n_virtual_copies, config.sim_spacing_mm)  # fmt: skip
    K = config.n_expressions
    V = len(phys.meshes["face"][0])
    names = ph.expression_names(K)
    style = sample_style(config, name)
    out = SynthOutput(part=part)
    its, contacts = [], []
    # --- static expressions
    if want["train"]:
        act_e, ang_e, pro_e = style(np.eye(K))
        jaw_e = ph.jaw_transforms(phys.frame, ang_e, pro_e)
        face_e, info_e = phys.solve(act_e, jaw_e, None, progress, desc=f"{name} expressions")
        its.append(info_e["iterations"])
        contacts.append((info_e["contact"], info_e["contact_unconverged"]))
    # --- performances
    rng = rng_for(config.seed, "capture", name)
    truth_split, capture_split = {}, {}
    for split in ("train", "test"):
        b, seq = sample_curves(config, name, split)
        if not want[split]:  # its draws only, so that the next split's noise is the same as in "all"
            _capture_noise(config, rng, len(b), V)
            continue
        act, ang, pro = style(b)
        jaw = ph.jaw_transforms(phys.frame, ang, pro)
        face, info = phys.solve(act, jaw, seq, progress, desc=f"{name} {split}")
        its.append(info["iterations"])
        contacts.append((info["contact"], info["contact_unconverged"]))
        pen, noise = _capture_noise(config, rng, len(b), V)
        noisy = _interpenetrate(face + noise, tpl, phys.frame, np.flatnonzero(pen), config.interpenetration_depth_mm)
        capture_split[split] = {"face": noisy, "mandible": jaw, "sequence": seq}
        truth_split[split] = {"blendweights": b, "activations": act, "jaw_angle": ang, "jaw_protrusion": pro,
                              "mandible": jaw, "face_clean": face, "interpenetrated": pen, "sequence": seq,
                              "contact": info["contact"]}  # fmt: skip
    # --- cross-identity truth on the test curves
    cross = {}
    if want["test"]:
        Tt = min(config.pair_frames, config.n_test_frames)  # the pair truth covers the first Tt test frames
        b_test, seq_test = truth_split["test"]["blendweights"][:Tt], truth_split["test"]["sequence"][:Tt]
        for key, pairs in (("transfer", config.transfer_pairs), ("retarget", config.retarget_pairs)):
            srcs = [src for tgt, src in pairs if tgt == name]
            res = {"sources": np.array(srcs, dtype=str), "blendweights": [], "activations": [], "jaw_angle": [],
                   "jaw_protrusion": [], "mandible": [], "face": []}  # fmt: skip
            for src in srcs:
                if key == "transfer":  # my geometry, the source's style, my test curves
                    bb, sq, st = b_test, seq_test, sample_style(config, src)
                else:  # my geometry and style, the source's test curves
                    (bb, sq), st = (v[:Tt] for v in sample_curves(config, src, "test")), style
                a, g, p = st(bb)
                jw = ph.jaw_transforms(phys.frame, g, p)
                f, info = phys.solve(a, jw, sq, progress, desc=f"{name} {key} {src}")
                its.append(info["iterations"])
                contacts.append((info["contact"], info["contact_unconverged"]))
                for k, v in (("blendweights", bb), ("activations", a), ("jaw_angle", g), ("jaw_protrusion", p),
                             ("mandible", jw), ("face", f)):  # fmt: skip
                    res[k].append(v)
            empty = {"blendweights": (Tt, K), "activations": (Tt, ph.M_MUSCLES), "jaw_angle": (Tt,),
                     "jaw_protrusion": (Tt,), "mandible": (Tt, 4, 4), "face": (Tt, V, 3)}  # fmt: skip
            for k, shp in empty.items():
                res[k] = np.stack(res[k]) if res[k] else np.zeros((0, *shp))
            res["sources"] = res["sources"].astype("<U64") if len(srcs) else np.zeros(0, "<U64")
            cross[key] = res
    t_sim = time.perf_counter() - t0 - t_tpl - t_vox
    hm = phys.hexmesh
    capture, truth = {}, {}
    if want["train"]:
        # --- capture
        m = phys.meshes
        capture["face.npz"] = {"vertices": m["face"][0], "faces": m["face"][1]}
        capture["skull.npz"] = {"vertices": m["skull"][0], "faces": m["skull"][1]}
        capture["mandible.npz"] = {"vertices": m["mandible"][0], "faces": m["mandible"][1]}
        capture["template.npz"] = {"face_vertices": tpl.face_vertices, "skull_vertices": tpl.skull_vertices,
                                   "mandible_vertices": tpl.mandible_vertices, "jaw_origin": tpl.jaw_origin,
                                   "jaw_axis": tpl.jaw_axis}  # fmt: skip
        capture["meta.npz"] = {"lip_mask": tpl.lip_mask.copy(), "jaw_origin": phys.frame[:3, 3].copy(),
                               "jaw_axis": phys.frame[:3, 0].copy(), "jaw_frame": phys.frame,
                               "expression_names": np.array(names, dtype="<U64"),
                               "fps": np.float64(config.fps)}  # fmt: skip
        capture["expressions.npz"] = {"face": face_e, "mandible": jaw_e}
        # --- truth
        truth["identity.npz"] = {**phys.params.to_arrays(), "upper_lip": tpl.upper_lip.copy(),
                                 "lower_lip": tpl.lower_lip.copy(), "name": np.array(name),
                                 "seed": np.int64(config.seed)}  # fmt: skip
        truth["style.npz"] = {**style.to_arrays(), "expression_names": np.array(names, dtype="<U64"),
                              "channel_names": np.array(ph.MUSCLE_NAMES + ph.JAW_CHANNELS, dtype="<U64")}  # fmt: skip
        muscles = ph.build_muscles(tpl, config.muscle_depth_mm, config.muscle_radius_mm)
        truth["muscles.npz"] = muscles.to_arrays()
        truth["hexmesh.npz"] = {"nodes": hm.nodes, "hexes": hm.hexes, "spacing_mm": np.float64(hm.spacing),
                                "origin_mm": hm.origin, "ijk": hm.ijk}  # fmt: skip
        truth["expressions.npz"] = {"blendweights": np.eye(K), "activations": act_e, "jaw_angle": ang_e,
                                    "jaw_protrusion": pro_e, "mandible": jaw_e, "face_clean": face_e}  # fmt: skip
        if config.contact_sheet:
            out.sheet = render_contact_sheet(m["face"][0], m["face"][1], face_e, names, title=name)
    for split in capture_split:
        capture[f"{split}.npz"] = capture_split[split]
        truth[f"{split}.npz"] = truth_split[split]
    truth.update({f"{k}.npz": v for k, v in cross.items()})
    # in the files' order (data_layout.md); each part makes exactly its files
    assert set(capture) == set(files["capture"]) - {"contact_sheet.png"} and set(truth) == set(files["truth"])
    out.capture = {f: capture[f] for f in files["capture"] if f in capture}
    out.truth = {f: truth[f] for f in files["truth"]}
    its = np.concatenate(its)
    n_contact = int(sum(c.sum() for c, _ in contacts))
    n_unconverged = int(sum(u.sum() for _, u in contacts))
    out.stats = {"identity": name, "part": part, "n_hexes": hm.n_hexes, "n_nodes": hm.n_nodes,
                 "n_virtual_copies": phys.report.n_virtual_copies, "n_face_vertices": len(tpl.face_vertices),
                 "n_frames": int(len(its)), "iterations_mean": float(its.mean()), "iterations_max": int(its.max()),
                 "n_contact_frames": n_contact, "n_contact_unconverged": n_unconverged,
                 "seconds_template": t_tpl, "seconds_voxelize_warp": t_vox, "seconds_simulate": t_sim,
                 "seconds_total": time.perf_counter() - t0, "cpu_seconds_total": time.process_time() - c0,
                 "torch_threads": torch_threads}  # fmt: skip
    log.info("%s (%s): %d frames simulated (PD iterations mean %.1f, max %d; %d with contact) in %.1f s total", name,
             part, len(its), its.mean(), its.max(), n_contact, out.stats["seconds_total"])  # fmt: skip
    return out


def render_contact_sheet(V0, F, faces, names, title="", tile=(220, 240)) -> np.ndarray:
    """(h,w,3) uint8 image: the neutral face and each expression, off-screen, coloured by displacement [mm]."""
    import os

    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True
    n = len(faces) + 1
    cols = min(n, 7)
    rows = (n + cols - 1) // cols
    pl = pv.Plotter(off_screen=True, shape=(rows, cols), window_size=(cols * tile[0], rows * tile[1]), border=False)
    tri = np.hstack([np.full((len(F), 1), 3), F]).ravel()
    disp = [np.linalg.norm(f - V0, axis=1) for f in faces]
    hi = max(float(np.percentile(np.concatenate(disp), 99)), 1e-3) if disp else 1.0
    for i in range(n):
        pl.subplot(i // cols, i % cols)
        pts = V0 if i == 0 else faces[i - 1]
        mesh = pv.PolyData(np.asarray(pts), tri)
        mesh["disp_mm"] = np.zeros(len(V0)) if i == 0 else disp[i - 1]
        pl.add_mesh(mesh, scalars="disp_mm", clim=(0, hi), cmap="viridis", show_scalar_bar=False, smooth_shading=True)
        pl.add_text(f"{title} neutral" if i == 0 else names[i - 1], font_size=8)
        pl.camera_position = [(25, -5, 330), (0, -5, 20), (0, 1, 0)]
    img = pl.screenshot(return_img=True)
    pl.close()
    return np.asarray(img)[..., :3]
