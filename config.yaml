# physface configuration: one section per stage; every key is described in
# workflow/schemas/config.schema.yaml (unknown keys are refused).

voxelize:
  spacing_mm: 3.0                 # cell edge length h [mm]
  subsamples: 4                   # samples per cell and axis for tissue and piece detection
  max_cells: 2000000              # refuse lattices whose bounding box exceeds this many cells
  shell_depth_mm: null            # limit tissue to a shell under the skin (null: the whole volume)
  min_bone_inside_fraction: 0.5   # refuse a bone with fewer of its vertices inside the face
  winding_threshold: 0.5          # inside = generalized winding number above this

simulate:
  mu: 1.0                         # shape-targeting stiffness
  attachment_weight: 100.0        # bone attachment stiffness kappa = attachment_weight * mu * h
  rtol: 1.0e-6                    # forward stop: ||grad E|| <= rtol ||grad E(rest)||
  max_iter: 2000                  # forward iteration cap (non-converged frames are an error)
  anderson: 10                    # Anderson history size (0: plain Projective Dynamics)
  adjoint_rtol: 1.0e-6            # backward stop: ||H lam - g|| <= adjoint_rtol ||g||
  adjoint_max_iter: 500           # conjugate-gradient cap before the direct fallback
  polar_tol: null                 # error bound of the polar rotations (null: rtol / 100)
  backend: auto                   # sparse Cholesky: auto (CHOLMOD on CPU if installed, else cholespy)
