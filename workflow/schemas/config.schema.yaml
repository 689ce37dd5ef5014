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
      unanchored:
        description: Tissue pieces (connected through shared faces) that no bone holds (none touches them, or at fewer than three points off one line) - drop them (a warning counts them) or keep them for fixed nodes.
        enum: [drop, keep]
        default: drop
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
  project_blendshapes:
    description: Projection of the performance frames onto the identity's K static expressions (physface project-blendshapes; ProjectConfig).
    type: object
    additionalProperties: false
    properties:
      smoothness:
        description: Temporal-smoothness weight between consecutive frames of one sequence [mm^2 per unit blendweight^2]; 0 is the independent per-frame bounded least squares.
        type: number
        minimum: 0
        default: 0.0
      tol:
        description: Stop when the projected-gradient step max |W - clip(W - grad/Lip)| is at most this (blendweight units).
        type: number
        exclusiveMinimum: 0
        default: 1.0e-10
      max_iter:
        description: Iteration cap of the bounded least-squares solver; not converging by then is an error.
        type: integer
        minimum: 1
        default: 50000
  pretrain_mapping:
    description: Per-identity mapping MLP from material to canonical space, Eq. 2 (physface pretrain-mapping; MappingConfig).
    type: object
    additionalProperties: false
    properties:
      width:
        description: Hidden units per layer of the mapping MLP.
        type: integer
        minimum: 1
        default: 64
      depth:
        description: Hidden layers of the mapping MLP.
        type: integer
        minimum: 1
        default: 3
      activation:
        description: Smooth hidden activation (the Jacobian must be differentiable).
        type: string
        enum: [silu, tanh, softplus]
        default: silu
      linear_skip:
        description: Add a linear term to the MLP output (carries the affine part of the map).
        type: boolean
        default: true
      steps:
        description: Adam steps.
        type: integer
        minimum: 1
        default: 2000
      lr:
        description: Initial learning rate (cosine decay to lr_final).
        type: number
        exclusiveMinimum: 0
        default: 3.0e-3
      lr_final:
        description: Learning rate at the last step.
        type: number
        exclusiveMinimum: 0
        default: 1.0e-4
      elastic_weight:
        description: lambda_e of Eq. 2, weight of the elastic term min_R ||grad phi - R||_F against the correspondence term (lengths in units of the face's half extent).
        type: number
        minimum: 0
        default: 0.05
      n_samples:
        description: N_e, soft-tissue samples per step for the elastic term.
        type: integer
        minimum: 1
        default: 2048
      resample_every:
        description: Draw fresh soft-tissue samples every this many steps.
        type: integer
        minimum: 1
        default: 100
      boneless_shell_depth_mm:
        description: Without bones (ICT-FaceKit), soft-tissue samples lie inside the face and within this depth of its surface [mm].
        type: number
        exclusiveMinimum: 0
        default: 15.0
      winding_threshold:
        description: A point is inside a surface when its generalized winding number exceeds this value.
        type: number
        exclusiveMinimum: 0
        exclusiveMaximum: 1
        default: 0.5
      eval_samples:
        description: Fresh soft-tissue samples for the report (elastic residual, fold fraction).
        type: integer
        minimum: 1
        default: 20000
      log_every:
        description: Write a loss line to the log every this many steps.
        type: integer
        minimum: 1
        default: 200
  imported:
    description: >-
      Identities from real data, by name: {source: ict, coefficients: FILE or a list, recordings: [CSV, ...]}
      (physface import-ict) or {source: capture, folder: DIR} (physface import-capture). They train and are
      evaluated beside the synthetic ones (the same expression names are required across every training
      identity); evaluation against the truth (style transfer, retargeting) uses the synthetic ones alone.
    type: object
    additionalProperties: false
    default: {}
    properties:
      train:
        description: Training identities by name, each with its source.
        type: object
        default: {}
        additionalProperties:
          type: object
          required: [source]
          properties:
            source: {enum: [ict, capture]}
            coefficients: {type: [string, array]}
            recordings: {type: array, items: {type: string}, minItems: 1}
            folder: {type: string}
          additionalProperties: false
      heldout:
        description: Held-out identities by name, each with its source.
        type: object
        default: {}
        additionalProperties:
          type: object
          required: [source]
          properties:
            source: {enum: [ict, capture]}
            coefficients: {type: [string, array]}
            recordings: {type: array, items: {type: string}, minItems: 1}
            folder: {type: string}
          additionalProperties: false
  import_ict:
    description: ICT-FaceKit identities (physface import-ict; ICTConfig), and where the FaceKit and the bones are.
    type: object
    additionalProperties: false
    default: {}
    properties:
      facekit: {type: string, description: ICT-FaceKit's FaceXModel folder., default: ""}
      bones: {type: string, description: The ArtiSynth jaw bones folder., default: ""}
      fps: {type: number, exclusiveMinimum: 0, description: Frame rate of the performance frames (the recordings subsampled)., default: 10.0}
      max_frames_per_recording: {type: integer, minimum: 1, description: At most this many frames of each recording., default: 200}
      test_recordings: {type: integer, minimum: 0, description: The last this many recordings are the test split., default: 1}
      lip_band_mm: {type: number, exclusiveMinimum: 0, description: "Lip mask - face vertices within this distance (along the surface) of the mouth's boundary loop, shrunk until it does not intersect itself at rest.", default: 6.0}
      bone_margin_mm: {type: number, minimum: 0, description: Least tissue depth over a fitted bone vertex., default: 2.0}
      skull_parts: {type: array, items: {type: string}, description: ArtiSynth meshes merged into the skull., default: [maxilla.obj, cranium.obj]}
      mandible_part: {type: string, description: ArtiSynth mesh of the mandible., default: jaw.obj}
      expressions:
        description: >-
          The capture's static expressions - FaceKit names, or name=a+b for a sum (to match another data set's
          names); null - all 53.
        type: [array, "null"]
        items: {type: string}
        default: null
  synth:
    description: Synthetic identities with ground truth (physface synth; SynthConfig).
    type: object
    additionalProperties: false
    properties:
      seed:
        description: 'Master seed: every random choice derives from (seed, identity name, purpose).'
        type: integer
        default: 0
        minimum: 0
      n_expressions:
        description: K, the number of blendweights / static expressions (ARKit-like names, numbered beyond 20).
        type: integer
        default: 20
        minimum: 1
      identities:
        description: Names of the synthetic identities, for training and held out.
        type: object
        additionalProperties: false
        required:
        - train
        - heldout
        properties:
          train:
            description: Training identities.
            type: array
            items:
              type: string
              minLength: 1
            default:
            - id0
            - id1
            - id2
            - id3
            - id4
            - id5
          heldout:
            description: Held-out identities.
            type: array
            items:
              type: string
              minLength: 1
            default:
            - id6
            - id7
        default:
          train:
          - id0
          - id1
          - id2
          - id3
          - id4
          - id5
          heldout:
          - id6
          - id7
      n_train_frames:
        description: Performance frames per identity for training.
        type: integer
        default: 300
        minimum: 1
      n_test_frames:
        description: Held-out performance frames per identity.
        type: integer
        default: 100
        minimum: 1
      sequence_frames:
        description: Frames per performance sequence (the last one of a split may be shorter).
        type: integer
        default: 100
        minimum: 1
      fps:
        description: Frame rate of the performance sequences [1/s].
        type: number
        default: 30.0
        exclusiveMinimum: 0
      events_per_second:
        description: Expression events (smooth bumps of one blendweight, peak 0.6-1) started per second of performance
          (several overlap at a time).
        type: number
        default: 5.0
        minimum: 0
      event_seconds:
        description: Mean duration of an expression event [s].
        type: number
        default: 1.0
        exclusiveMinimum: 0
      noise_mm:
        description: Standard deviation of the Gaussian capture noise per vertex coordinate [mm].
        type: number
        default: 0.05
        minimum: 0
      interpenetration_fraction:
        description: Fraction of performance frames whose lower lip is pushed into the upper lip.
        type: number
        default: 0.05
        minimum: 0
        maximum: 1
      interpenetration_depth_mm:
        description: How far those lower-lip vertices are pushed up [mm].
        type: number
        default: 0.8
        minimum: 0
      face_vertices:
        description: About this many face vertices in the template.
        type: integer
        default: 3000
        minimum: 100
      bone_vertices:
        description: About this many vertices per bone (skull, mandible) in the template.
        type: integer
        default: 800
        minimum: 50
      lip_gap_mm:
        description: Thickness of the mouth slit at rest [mm]; below sim_spacing_mm.
        type: number
        default: 0.7
        exclusiveMinimum: 0
      contour_grid_mm:
        description: Step of the grid the template surfaces are contoured on [mm].
        type: number
        default: 1.5
        exclusiveMinimum: 0
      sim_spacing_mm:
        description: Lattice spacing of the ground-truth simulation [mm].
        type: number
        default: 6.5
        exclusiveMinimum: 0
      voxel_subsamples:
        description: Samples per cell and axis of the ground-truth voxelization.
        type: integer
        default: 4
        minimum: 1
      rtol:
        description: Forward stop of the ground-truth solves (as simulate.rtol).
        type: number
        default: 1.0e-06
        exclusiveMinimum: 0
      max_iter:
        description: Iteration cap of the ground-truth solves.
        type: integer
        default: 2000
        minimum: 1
      anderson:
        description: Anderson history size of the ground-truth solves.
        type: integer
        default: 10
        minimum: 0
      attachment_weight:
        description: Bone attachment stiffness of the ground-truth solves (as simulate.attachment_weight).
        type: number
        default: 100.0
        exclusiveMinimum: 0
      batch:
        description: Frames solved together (warm-started from the previous batch's solutions, extrapolated in time).
        type: integer
        default: 2
        minimum: 1
      identity_scale:
        description: 'Multiplies every amplitude of the identity deformations (0: all identities are the template).'
        type: number
        default: 1.0
        minimum: 0
      style_strength:
        description: 'Multiplies every per-identity style perturbation (0: the shared base style).'
        type: number
        default: 1.0
        minimum: 0
      activation_max:
        description: Saturation of the muscle activations, a = a_max tanh(u / a_max).
        type: number
        default: 1.0
        exclusiveMinimum: 0
      jaw_angle_max:
        description: Saturation of the jaw opening angle [rad].
        type: number
        default: 0.3
        exclusiveMinimum: 0
      protrusion_max_mm:
        description: Saturation of the jaw protrusion [mm].
        type: number
        default: 3.0
        exclusiveMinimum: 0
      muscle_radius_mm:
        description: Radius of the muscles' Gaussian tube support [mm].
        type: number
        default: 9.0
        exclusiveMinimum: 0
      muscle_depth_mm:
        description: Depth of the muscle lines under the skin [mm].
        type: number
        default: 4.0
        minimum: 0
      transfer_pairs:
        description: '[target, source] pairs: the target''s geometry performing the source''s style on the target''s
          test curves (style-transfer truth). Evaluation scores the pairs with a training source; a held-out target
          is driven through its own lattice and mapping.'
        type: array
        items: &id001
          type: array
          items:
            type: string
            minLength: 1
          minItems: 2
          maxItems: 2
        default:
        - - id0
          - id1
        - - id1
          - id0
      retarget_pairs:
        description: '[target, source] pairs: the target''s geometry and style driven by the source''s test blendweights
          (retargeting truth). Evaluation scores those with a training target; the source may be held out (its
          projected test blendweights drive the target).'
        type: array
        items: *id001
        default:
        - - id0
          - id1
        - - id1
          - id0
      pair_frames:
        description: 'Test frames with transfer/retarget truth: the first min(pair_frames, n_test_frames) of the test
          curves.'
        type: integer
        default: 50
        minimum: 1
      contact_sheet:
        description: 'Render the K expressions to capture/contact_sheet.png (false: a 1x1 placeholder image).'
        type: boolean
        default: true
      contact:
        description: >-
          IPC contact at the lips of the ground truth (ContactConfig fields, as infer.contact; {} - its defaults):
          a frame whose contact-free equilibrium makes the lip region intersect itself is solved again with the
          barrier, so that no truth face interpenetrates; null - contact-free truth.
        type: [object, "null"]
        default: {}
        if: {type: object}
        then: {$ref: "#/properties/infer/properties/contact"}
      template:
        description: >-
          The canonical template every synthetic identity deforms - procedural (the generator's own mask, built
          from face_vertices, bone_vertices, lip_gap_mm, contour_grid_mm; no download) or ict (an ICT-FaceKit
          identity's head with ArtiSynth's bones fitted into it, as physface import-ict makes it; the muscle lines
          and identity modes are carried onto it through landmarks). Paths are relative to the run directory.
          Absent - procedural (no default is filled in, so the default configuration's synth settings, and with
          them its DAG, stay as they were).
        type: object
        additionalProperties: false
        required: [source]
        properties:
          source:
            description: procedural or ict.
            enum: [procedural, ict]
            default: procedural
          facekit:
            description: 'ict - ICT-FaceKit''s FaceXModel folder.'
            type: string
            default: ""
          bones:
            description: 'ict - the ArtiSynth jaw bones folder (maxilla.obj, cranium.obj, jaw.obj, coarse_alignment_to_ict.json).'
            type: string
            default: ""
          coefficients:
            description: 'ict - the FaceKit identity''s coefficients - a JSON file (identity_coefficients) or a list (empty - the generic head).'
            type: [string, array]
            items: {type: number}
            default: []
          rest_jaw_open:
            description: >-
              ict - weight of the FaceKit's jawOpen in the rest pose, in [0, 1) - parted lips (the FaceKit's
              closed lips touch, and the truth lattice glues touching lips - the upper lip then follows the jaw).
            type: number
            minimum: 0
            exclusiveMaximum: 1
            default: 0.15
  seed:
    description: Seed of the learned stages (mapping pretraining, actuation training, evaluation).
    type: integer
    default: 0
  device:
    description: >-
      Torch device of the learned stages (pretrain_mapping, train_actuation, finetune_contact, evaluate_model,
      infer) - cpu or cuda[:i]; with cuda their jobs request a GPU (resource gpu=1, what Snakemake's SLURM
      executor turns into a GPU request).
    type: string
    pattern: "^(cpu|cuda(:[0-9]+)?)$"
    default: cpu
  experiments:
    description: Which trained models the DAG builds.
    type: object
    additionalProperties: false
    properties:
      variants:
        description: Models trained and evaluated by the default target (snakemake / rule all).
        type: array
        items: {enum: [N, CS, CSL, CSW, CSWL, displacement, single, yang2022]}
        default: [CSWL]
      table1:
        description: Models trained and evaluated by `snakemake table1` (the paper's Table 1).
        type: array
        items: {enum: [N, CS, CSL, CSW, CSWL, displacement, single, yang2022]}
        default: [N, CS, CSL, CSW, CSWL, displacement, single, yang2022]
      table1_seeds:
        description: >-
          Training seeds of every Table 1 model (mean and spread over them); the top-level seed's models keep their
          names, another seed n's are named <model>-seed<n>. Empty - the top-level seed alone.
        type: array
        items: {type: integer, minimum: 0}
        uniqueItems: true
        default: [0, 1]
      single_identities:
        description: Training identities that get their own single-identity models (empty - the first three).
        type: array
        items: {type: string}
        default: []
      variant_settings:
        description: >-
          Per Table 1 variant, train_actuation settings that replace the section's (whole keys, e.g. a
          variant's own learning rate); checked by train-actuation like the section itself.
        type: object
        propertyNames: {enum: [N, CS, CSL, CSW, CSWL, displacement, single, yang2022]}
        additionalProperties: {type: object}
        default: {}
      cross_identity:
        description: Models also scored on style transfer and retargeting against the synthetic truth.
        type: array
        items: {enum: [N, CS, CSL, CSW, CSWL, displacement]}
        default: [CSWL, N]
      tsne_points:
        description: >-
          Modulation codes in a model's T-SNE panel (tsne.png), an equal sample of every style; 0 embeds every
          code. The style scores (kNN, silhouette) use every code.
        type: integer
        minimum: 0
        default: 6000
      infer:
        description: >-
          The inference examples of the DAG, per training identity (rule infer_summary): its test sequence
          reconstructed, in the next identity's style (transfer), driven by the next identity's blendweights
          (retarget), with lip friction, with one side paralysed and with a scaled mandible; all with and
          without IPC.
        type: object
        additionalProperties: false
        default: {}
        properties:
          model:
            description: Trained model that drives them (a multi-identity variant).
            enum: [N, CS, CSL, CSW, CSWL]
            default: CSWL
          frames:
            description: First test frames used by the transfer, retarget and effect examples.
            type: integer
            minimum: 1
            default: 30
          reconstruct_frames:
            description: First test frames reconstructed (reconstruct, finetuned; the effects' reference).
            type: integer
            minimum: 1
            default: 100
          friction:
            description: Lip friction coefficient of the friction example.
            type: number
            minimum: 0
            default: 0.5
          paralysis:
            description: Paralysed region of the paralysis example.
            enum: [left, right, upper, lower]
            default: left
          osteotomy_scale:
            description: Scale of the mandible about its hinge in the osteotomy example.
            type: number
            exclusiveMinimum: 0
            default: 1.1
          jaw_close_deg:
            description: The press example closes the jaw this many degrees beyond the model's (lips pressed).
            type: number
            default: 8.0
  fit_lattice:
    description: Per training frame the lattice deformation that meets the capture and the bones (physface fit-lattice; InversionConfig), the start of physics-informed training.
    type: object
    additionalProperties: false
    properties:
      face_weight:
        description: Stiffness of the face constraint per face vertex, in units of mu * h.
        type: number
        exclusiveMinimum: 0
        default: 10.0
      bone_weight:
        description: Stiffness of the bone constraint per attached bone vertex, in units of mu * h (at least simulate.attachment_weight, or the simulator pulls the bones back).
        type: number
        exclusiveMinimum: 0
        default: 1000.0
      rtol:
        description: Stop of the as-rigid-as-possible solve, ||grad|| <= rtol ||grad(rest)||.
        type: number
        exclusiveMinimum: 0
        default: 1.0e-4
      max_iter:
        description: Iteration cap of the solve (frames that do not converge are an error).
        type: integer
        minimum: 1
        default: 1000
      anderson:
        description: Anderson history of the solve.
        type: integer
        minimum: 0
        default: 10
      batch:
        description: Frames solved together (warm-started from the previous batch of the same sequence).
        type: integer
        minimum: 1
        default: 16
      backend:
        description: Sparse Cholesky backend (as simulate.backend).
        enum: [auto, cholmod, cholespy, superlu]
        default: auto
  train_actuation:
    description: Multi-identity actuation training (physface train-actuation; TrainConfig).
    type: object
    additionalProperties: false
    properties:
      variant:
        description: Table 1 variant; set per model by the DAG (experiments), not here.
        enum: [N, CS, CSL, CSW, CSWL, displacement, single, yang2022]
        default: CSWL
      steps:
        description: Optimizer steps.
        type: integer
        minimum: 0
        default: 1000
      lr:
        description: Adam learning rate at the start (cosine decay to lr_final).
        type: number
        exclusiveMinimum: 0
        default: 3.0e-3
      lr_final:
        description: Learning rate at the last step.
        type: number
        exclusiveMinimum: 0
        default: 1.0e-4
      lr_lipschitz_scale:
        description: Learning rate of the trainable Lipschitz bounds c_i relative to the other parameters (Lipschitz variants); with Adam a bound moves by about its learning rate per step, so at the shared rate a short schedule leaves the bounds near their initial values.
        type: number
        exclusiveMinimum: 0
        default: 1.0
      identities_per_step:
        description: Identities in one step's batch.
        type: integer
        minimum: 1
        default: 2
      frames_per_identity:
        description: Frames per identity in one step's batch.
        type: integer
        minimum: 1
        default: 2
      w_normal:
        description: Weight of the normal term of Eq. 4 (positions have weight 1).
        type: number
        minimum: 0
        default: 1.0
      w_act:
        description: lambda_act of Eq. 7 (the actuation regularizer of Eq. 5).
        type: number
        minimum: 0
        default: 0.01
      w_lip:
        description: lambda_lip of Eq. 7 (the Lipschitz term of Eq. 6; Lipschitz variants only).
        type: number
        minimum: 0
        default: 1.0e-6
      w_jaw:
        description: Weight of the jaw supervision, the mean distance [mm] of the mandible's attached points moved by the jaw network's transform to them moved by the tracked transform.
        type: number
        minimum: 0
        default: 1.0
      jaw_frames:
        description: Frames per training identity (all identities, every step) in the jaw supervision; it needs no simulation.
        type: integer
        minimum: 1
        default: 64
      jaw_points:
        description: At most this many of the mandible's attached points in the jaw supervision (evenly strided).
        type: integer
        minimum: 1
        default: 512
      act_samples:
        description: N_a, Gauss points sampled per frame for the actuation regularizer.
        type: integer
        minimum: 1
        default: 2048
      val_sequences:
        description: Validation split - the last this many performance sequences of every identity's training capture are held out (never trained on); settings, schedules and the early stop are chosen on them (0 - no validation).
        type: integer
        minimum: 0
        default: 1
      val_frames:
        description: Held-out frames per identity simulated at each validation (evenly strided over its validation frames).
        type: integer
        minimum: 1
        default: 10
      val_every:
        description: Steps between validations (and one when the physics-informed regression ends).
        type: integer
        minimum: 1
        default: 25
      patience:
        description: Early stop after this many validations in a row without a new best (relative gain below min_improvement); the written model is the best by validation error (0 - never stop early).
        type: integer
        minimum: 0
        default: 4
      min_improvement:
        description: Relative drop of the validation error that counts as a new best.
        type: number
        minimum: 0
        default: 0.005
      fit_steps:
        description: Physics-informed start (physics variants) - steps of supervised regression of the actuation network onto the inverted actuations A* = S(F) of the fitted lattices (fit_lattice), with the jaw term, before the end-to-end steps (0 - none).
        type: integer
        minimum: 0
        default: 0
      fit_val_every:
        description: Steps between validations during the regression (0 - only when it ends).
        type: integer
        minimum: 0
        default: 0
      fit_lr:
        description: Adam learning rate at the start of the regression (cosine decay to lr_final).
        type: number
        exclusiveMinimum: 0
        default: 3.0e-3
      fit_loss:
        description: Regression loss - frobenius (squared distance to A* at fit_points random Gauss points) or force (the force imbalance the predicted actuation leaves at the fitted lattice, f = div(R* (A - A*)), in the energy norm f^T K^-1 f of the factored simulator matrix relative to that of A = I, over every Gauss point of fit_frames frames).
        enum: [frobenius, force]
        default: frobenius
      fit_coef_weight:
        description: With network.basis_components - weight of the squared error of the component weights against the training frames' own coefficients (RMS 1 each), beside the regression loss.
        type: number
        minimum: 0
        default: 0.03
      fit_frames:
        description: Training frames per identity in each regression step (every identity, every step).
        type: integer
        minimum: 1
        default: 8
      fit_points:
        description: Random Gauss points per identity and regression step.
        type: integer
        minimum: 1
        default: 2048
      fit_min_stretch:
        description: Lower clamp of the principal stretches of A*.
        type: number
        exclusiveMinimum: 0
        exclusiveMaximum: 1
        default: 0.2
      fit_max_stretch:
        description: Upper clamp of the principal stretches of A*.
        type: number
        exclusiveMinimum: 1
        default: 5.0
      expression_basis:
        description: Start the model from the identity's linear rig - the actuation is its actuation basis (A*_k - I inverted from the lattice fitted to each static expression, in the network's frame) mixed by the blendweights plus N_A's output, and the jaw N_B's output plus the blend of the expressions' mandible transforms; the displacement variant adds its output to the linear blendshape rig. Needs every identity's expressions.npz.
        type: boolean
        default: false
      kernel_mixing:
        description: With expression_basis (physics variants) and fit_steps > 0 - the basis' mixing weights start from a closed-form map fitted per identity to its training frames, c(b) = [b, 0] + [1, b] W + sum_t k(b, b_t) alpha_t (a ridge correction of the actuation rig [b, 0] plus an RBF kernel ridge on what is left, fitted to each frame's least-squares weights of the basis against its A*; width and ridge weight, or the rig alone, chosen on the training frames' last sequence; the rig where that sequence leaves too few frames beside it) instead of [b, 0]; MLP_c adds its output. Stored with the bases (bases.npz).
        type: boolean
        default: false
      displacement_scale_mm:
        description: Displacement variant only, network output times this is the face displacement [mm].
        type: number
        exclusiveMinimum: 0
        default: 10.0
      checkpoint_every:
        description: Steps between checkpoints (a killed run resumes from the last one).
        type: integer
        minimum: 1
        default: 50
      log_every:
        description: Steps between loss lines in the log.
        type: integer
        minimum: 1
        default: 10
      seed:
        description: Seed of initialization and frame sampling; the DAG passes the top-level seed.
        type: integer
        default: 0
      network:
        description: Sizes of the constraint generator (NetworkConfig); K, Lipschitz and SIREN-everywhere follow from the data and the variant.
        type: object
        additionalProperties: false
        default: {}
        properties:
          style_dim: {description: "Size of each identity's learned style code.", type: integer, minimum: 1, default: 16}
          code_width: {description: "Width of the expression and style MLPs.", type: integer, minimum: 1, default: 64}
          width: {description: "Hidden width of the actuation network N_A.", type: integer, minimum: 1, default: 64}
          depth: {description: "Hidden layers of N_A (the first one SIREN).", type: integer, minimum: 1, default: 4}
          omega0: {description: "SIREN frequency of the first layer.", type: number, exclusiveMinimum: 0, default: 30.0}
          input_scale_mm: {description: "Canonical coordinates are divided by this before N_A [mm].", type: number, exclusiveMinimum: 0, default: 100.0}
          grid_resolution: {description: "Cells per axis of a learned feature grid over the canonical box, sampled trilinearly and added to N_A's first hidden layer (0 - none, the paper's network).", type: integer, minimum: 0, default: 0}
          grid_features: {description: "Features per grid cell.", type: integer, minimum: 1, default: 8}
          basis_mixing: {description: "With expression_basis - an MLP of the activation code gives the basis' mixing weights c = b + MLP_c(z) in place of the blendweights b.", type: boolean, default: false}
          basis_components: {description: "With basis_mixing - J more basis rows, the principal components of what the static expressions miss in the identity's training frames' inverted actuations (needs fit_steps > 0), weighed by J more MLP_c outputs that start at 0 (0 - the expressions' basis alone).", type: integer, minimum: 0, default: 0}
          expression_heads: {description: "N_A outputs K + 1 actuation fields mixed by the blendweights, a = a_0 + sum_k b_k a_k, all from the one modulated network (false - one field, the paper's network).", type: boolean, default: false}
      simulate:
        description: Simulator settings while training (SimConfig fields, as the simulate section).
        $ref: "#/properties/simulate"
        default: {}
      contact:
        description: >-
          IPC settings (ContactConfig) to train with contact (differentiable collision); null - no contact.
          Set for the fine-tuning of the finetune_contact section, not here.
        type: [object, "null"]
        default: null
        if: {type: object}
        then: {$ref: "#/properties/infer/properties/contact"}
  finetune_contact:
    description: >-
      Fine-tuning of the inference model with differentiable collision (paper Fig. 16; rule finetune_contact):
      train-actuation from the trained model with these settings over train_actuation's.
    type: object
    additionalProperties: false
    properties:
      steps:
        description: Optimizer steps of the fine-tuning.
        type: integer
        minimum: 0
        default: 20
      lr:
        description: Adam learning rate at the start.
        type: number
        exclusiveMinimum: 0
        default: 1.0e-4
      lr_final:
        description: Learning rate at the last step.
        type: number
        exclusiveMinimum: 0
        default: 1.0e-5
      identities_per_step:
        description: Identities in one step's batch.
        type: integer
        minimum: 1
        default: 2
      frames_per_identity:
        description: Frames per identity in one step's batch.
        type: integer
        minimum: 1
        default: 2
      checkpoint_every:
        description: Steps between checkpoints.
        type: integer
        minimum: 1
        default: 5
      log_every:
        description: Steps between loss lines.
        type: integer
        minimum: 1
        default: 1
      val_frames:
        description: >-
          Validation frames per identity, each an IPC solve (null - train_actuation's val_frames); the start is
          validated before the first step.
        type: [integer, "null"]
        minimum: 1
        default: null
      contact:
        description: IPC settings (ContactConfig) of the training solves; null - those of the infer section.
        type: [object, "null"]
        default: null
        if: {type: object}
        then: {$ref: "#/properties/infer/properties/contact"}
  infer:
    description: Inference with contact and effects (physface infer; InferConfig).
    type: object
    additionalProperties: false
    properties:
      batch:
        description: Frames solved together without contact.
        type: integer
        minimum: 1
        default: 8
      contact:
        description: IPC settings (ContactConfig); null for the defaults.
        type: [object, "null"]
        additionalProperties: false
        default: null
        properties:
          dhat_mm: {description: "Barrier activation distance [mm].", type: number, exclusiveMinimum: 0, default: 0.2}
          barrier_stiffness: {description: "Fixed barrier stiffness (null - adaptive as ipctk provides it).", type: [number, "null"], default: null}
          rtol: {description: "Stop when the total gradient is below rtol times the rest gradient.", type: number, exclusiveMinimum: 0, default: 1.0e-5}
          max_iter: {description: "Newton iteration cap per frame.", type: integer, minimum: 1, default: 100}
          max_step_mm: {description: "Largest node displacement of one iteration [mm].", type: number, exclusiveMinimum: 0, default: 1.0}
          cg_max_iter: {description: "Conjugate-gradient cap per Newton direction.", type: integer, minimum: 1, default: 200}
          friction: {description: "Lip friction coefficient mu (0 - frictionless).", type: number, minimum: 0, default: 0.0}
          friction_eps_mm: {description: "Sliding below this displacement per frame counts as sticking [mm].", type: number, exclusiveMinimum: 0, default: 1.0e-3}
          band_mm: {description: "Collision proxy - the lip mask grown by this distance on the rest face [mm] (the skin and mouth lining the lips can reach); null - the whole face surface.", type: [number, "null"], minimum: 0, default: 20.0}
          preconditioner: {description: "CG preconditioner of the Newton directions - contact (the inverse of the elastic matrix plus the contact Hessian: a low-rank update of the simulator's factorization while few vertices touch, else factored per iteration), elastic (the simulator's factorization alone).", enum: [contact, elastic], default: contact}
      paralysis_strength:
        description: Blend of the actuation towards identity inside the paralysis region (1 = fully paralysed).
        type: number
        minimum: 0
        maximum: 1
        default: 1.0
      allow_unconverged:
        description: Keep IPC frames that miss the contact tolerance, recorded as unconverged in anim.npz and report.json (false - stop with an error naming the frame).
        type: boolean
        default: false
