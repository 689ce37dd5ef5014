"""Synthetic identities with ground truth (method.md section 6): template, identities, physics, generator.

Only this package and the evaluation stage may touch an identity's ``truth/`` folder.
"""

from .generate import (
    CAPTURE_FILES,
    PARTS,
    TRUTH_FILES,
    SynthConfig,
    SynthOutput,
    generate_identity,
    identity_physics,
    part_files,
    sample_curves,  # fmt: skip
    sample_identity,
    sample_style,
)
from .identity import IdentityParams, psi, psi_inverse, psi_jacobian
from .template import Template, build_template

__all__ = ["CAPTURE_FILES", "PARTS", "TRUTH_FILES", "IdentityParams", "SynthConfig", "SynthOutput", "Template",
           "build_template", "generate_identity", "identity_physics", "part_files", "psi", "psi_inverse",
           "psi_jacobian",
           "sample_curves", "sample_identity", "sample_style"]  # fmt: skip
