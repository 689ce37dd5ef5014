$schema: "https://json-schema.org/draft/2020-12/schema"
description: physface pipeline configuration (config.yaml). One object per stage; unknown keys are refused.
type: object
additionalProperties: false
properties:
  voxelize:
    description: Soft-tissue hex voxelization and surface embedding (physface voxelize; VoxelizeConfig).
    type: object
    additionalProperties: false
    required: [spacing_mm]
    properties:
      spacing_mm:
        description: Cell edge length h [mm].
        type: number
        exclusiveMinimum: 0
        default: 3.0
      subsamples:
        description: Samples per cell and axis used to classify tissue and split cells into pieces.
        type: integer
        minimum: 1
        default: 4
      max_cells:
        description: Refuse a face whose padded bounding-box lattice would have more cells than this.
        type: integer
        minimum: 1
        default: 2000000
      shell_depth_mm:
        description: If set, tissue is limited to this depth under the face surface [mm] (for heads without a full skull).
        type: [number, "null"]
        exclusiveMinimum: 0
        default: null
      min_bone_inside_fraction:
        description: Refuse a bone when fewer of its vertices than this fraction lie inside the face (cavities such as the mouth count as inside).
        type: number
        minimum: 0
        maximum: 1
        default: 0.5
      winding_threshold:
        description: A point is inside a surface when its generalized winding number exceeds this value.
        type: number
        exclusiveMinimum: 0
        exclusiveMaximum: 1
        default: 0.5
  simulate:
    description: Shape-targeting simulator (SimConfig), used by every stage that simulates.
    type: object
    additionalProperties: false
    properties:
      mu:
        description: Shape-targeting stiffness [energy / mm^3]; only its ratio to the attachment stiffness matters.
        type: number
        exclusiveMinimum: 0
        default: 1.0
      attachment_weight:
        description: Bone attachment stiffness per attached bone vertex, kappa = attachment_weight * mu * h.
        type: number
        exclusiveMinimum: 0
        default: 100.0
      rtol:
        description: Forward stop, ||grad E(x)|| <= rtol * ||grad E(rest)||.
        type: number
        exclusiveMinimum: 0
        default: 1.0e-6
      max_iter:
        description: Forward iteration cap; frames not converged by then are reported as an error.
        type: integer
        minimum: 1
        default: 2000
      anderson:
        description: Anderson acceleration history size (0 = plain Projective Dynamics).
        type: integer
        minimum: 0
        default: 10
      adjoint_rtol:
        description: Backward stop, ||H lam - g|| <= adjoint_rtol * ||g||.
        type: number
        exclusiveMinimum: 0
        default: 1.0e-6
      adjoint_max_iter:
        description: Conjugate-gradient iteration cap of the adjoint before the direct fallback.
        type: integer
        minimum: 1
        default: 500
      polar_tol:
        description: Error bound (max abs entry) of the batched polar rotations; null means rtol / 100.
        type: [number, "null"]
        exclusiveMinimum: 0
        default: null
      backend:
        description: Sparse Cholesky backend of the constant PD matrix.
        type: string
        enum: [auto, cholmod, cholespy, superlu]
        default: auto
