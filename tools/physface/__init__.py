"""physface: an implicit physical face model driven by expression and style (Yang et al., SIGGRAPH Asia 2023).

Library layers: :mod:`physface.lattice` (hex lattices), :mod:`physface.voxelize` (soft-tissue voxelization and
embedding), :mod:`physface.polar` (batched 3x3 polar decomposition and its differential),
:mod:`physface.sim` (Projective Dynamics shape-targeting simulator with the DiffPD adjoint) and
:mod:`physface.layer` (the simulator as a ``torch.autograd.Function``). Stage CLIs live in :mod:`physface.cli`.
"""

__version__ = "0.1.0"
