"""``physface simulate``: run the shape-targeting simulator by hand on given actuations."""

from __future__ import annotations

import logging

import click

from .options import IN_FILE, OUT_FILE, common_options, config_option, threads_option

log = logging.getLogger("physface.simulate")


@click.command("simulate")
@click.option("--hexmesh", required=True, type=IN_FILE, help="hexmesh.npz (physface voxelize).")
@click.option(
    "--embedding",
    type=IN_FILE,
    default=None,
    help="embedding.npz; its skull and mandible vertices are attached to their bones.",
)
@click.option(
    "--actuation", required=True, type=IN_FILE, help="A.npz with A (T,H,8,3,3) symmetric actuations."
)
@click.option(
    "--jaw",
    type=IN_FILE,
    default=None,
    help="jaw.npz with transforms (T,4,4): the mandible's rigid motion per frame (identity if absent).",
)
@click.option(
    "--fixed",
    type=IN_FILE,
    default=None,
    help="fixed.npz with nodes (n,): node indices held at rest.",
)
@click.option(
    "--ipc-lips",
    type=IN_FILE,
    default=None,
    help="Solve with IPC contact on this part of the embedded face: an npz with lip_mask (V,) bool (capture "
    "meta.npz) or vertices (n,) indices.",
)
@click.option("--contact", "contact_json", default=None, help="Contact settings (ContactConfig fields) as JSON.")
@click.option("--out", required=True, type=OUT_FILE, help="Output sim.npz.")
@click.option("--config", "config_json", default=None, help="Simulator settings (SimConfig fields) as JSON.")
@click.option("--batch", type=int, default=16, show_default=True, help="Frames solved together.")
@threads_option()
@common_options(seed=False)
def command(hexmesh, embedding, actuation, jaw, fixed, ipc_lips, contact_json, out, config_json, batch, threads, device,
            progress):  # fmt: skip
    """Solve the quasi-static equilibrium of every frame of an actuation sequence.

    Frames are solved in batches (extra right-hand sides of one factorization), each batch warm-started from
    the previous frame's solution. A frame that does not converge stops the run with its index. With
    --ipc-lips the frames are solved one after another with IPC contact on the lips (the first from the rest
    shape); sim.npz then also holds contact_min_distance_mm, contact_n_collisions and contact_converged.

    Example:

    \b
        # A = I (the rest shape) at every Gauss point, the mandible as tracked in id0's test frames
        python -c "import numpy as np; jaw = np.load('results/id0/capture/test.npz')['mandible']; \\
            H = len(np.load('results/id0/voxelize/hexmesh.npz')['hexes']); \\
            np.savez('A.npz', A=np.tile(np.eye(3), (len(jaw), H, 8, 1, 1))); np.savez('jaw.npz', transforms=jaw)"
        physface simulate --hexmesh results/id0/voxelize/hexmesh.npz \\
            --embedding results/id0/voxelize/embedding.npz --actuation A.npz --jaw jaw.npz --out sim.npz
    """
    import torch

    from ..sim import SimConfig
    from ..simulate import SimulationInputs, run_simulation

    torch.set_num_threads(threads)

    try:
        cfg = SimConfig.from_dict(config_option(config_json))
    except (ValueError, TypeError) as exc:
        raise click.BadParameter(str(exc), param_hint="--config") from exc
    if batch < 1:
        raise click.BadParameter("must be at least 1", param_hint="--batch")
    inputs = SimulationInputs.load(hexmesh, actuation, embedding=embedding, jaw=jaw, fixed=fixed)
    lips = None
    if ipc_lips is not None:
        import numpy as np

        from ..io import InputError, load_npz

        if inputs.embedding is None or "face" not in inputs.embedding:
            raise click.BadParameter("needs --embedding with an embedded face", param_hint="--ipc-lips")
        V = len(inputs.embedding["face"].hex)
        d = load_npz(ipc_lips)
        if "lip_mask" in d:
            lips = np.asarray(d["lip_mask"], bool)
            if lips.shape != (V,):
                raise InputError(ipc_lips, f"lip_mask must be ({V},) to match the embedded face, got {lips.shape}")
        elif "vertices" in d:
            idx = np.asarray(d["vertices"]).astype(int).ravel()
            if len(idx) == 0 or idx.min() < 0 or idx.max() >= V:
                raise InputError(ipc_lips, f"vertices must be indices in [0, {V})")
            lips = np.zeros(V, bool)
            lips[idx] = True
        else:
            raise InputError(ipc_lips, "holds neither lip_mask nor vertices")
        try:
            from ..contact import ContactConfig

            ContactConfig.from_dict(config_option(contact_json))
        except (ValueError, TypeError) as exc:
            raise click.BadParameter(str(exc), param_hint="--contact") from exc
    from ..sim import ConvergenceError

    try:
        result = run_simulation(inputs, cfg, device=device, batch=batch, progress=progress, contact_lips=lips,
                                contact=config_option(contact_json) if lips is not None else None)  # fmt: skip
    except ConvergenceError as exc:
        raise click.ClickException(f"{actuation}: {exc}; nothing was written") from exc
    result.save(out)
    log.info(
        "wrote %s (%d frames, iterations %d..%d)",
        out,
        len(result.iterations),
        result.iterations.min(),
        result.iterations.max(),
    )
