# physface configuration: one section per stage; every key is described in
# workflow/schemas/config.schema.yaml (unknown keys are refused).

seed: 0                           # seed of the learned stages (mapping, training, evaluation)
device: cpu                       # torch device of the learned stages (cuda: their jobs request a GPU)

experiments:
  variants: [CSWL]                # models trained and evaluated by `snakemake` (rule all)
  table1: [N, CS, CSL, CSW, CSWL, displacement, single, yang2022]  # `snakemake table1`
  table1_seeds: [0, 1]            # every Table 1 model once per seed (mean and spread); seed 1's: <model>-seed1
  single_identities: [id0, id1, id2]  # identities with their own single-identity models (single, yang2022)
  variant_settings:               # train_actuation keys of one variant over the section's
    displacement: {steps: 1500, lr: 3.0e-3, val_every: 100}  # no physics: validation 0.99 mm at step 200, 0.73 at 1600
    yang2022: {lr: 1.0e-5}        # SIREN in every layer: a third of the others' lr, the ratio that trained it best at 300 steps before
  cross_identity: [CSWL, N]       # models scored on style transfer / retargeting against the synthetic truth
  tsne_points: 6000               # codes in a model's T-SNE panel (all 21,600 of the default: 7 min instead of 45 s on one core)
  infer:                          # inference examples per training identity (results/{identity}/infer/{task})
    model: CSWL                   # the trained model that drives them
    frames: 30                    # first test frames of the transfer, retarget and effect examples
    reconstruct_frames: 100       # first test frames reconstructed (with and without IPC, and fine-tuned)
    friction: 0.5                 # lip friction coefficient of the friction example
    paralysis: left               # paralysed region of the paralysis example
    osteotomy_scale: 1.1          # mandible scale about its hinge in the osteotomy example
    jaw_close_deg: 8.0            # the press example: jaw closed this much beyond the model's (lips pressed)

voxelize:
  spacing_mm: 6.0                 # cell edge length h [mm] (~3-5k hexes on the synthetic faces)
  subsamples: 4                   # samples per cell and axis for tissue and piece detection
  max_cells: 2000000              # refuse lattices whose bounding box exceeds this many cells
  shell_depth_mm: null            # limit tissue to a shell under the skin (null: the whole volume)
  min_bone_inside_fraction: 0.5   # refuse a bone with fewer of its vertices inside the face
  winding_threshold: 0.5          # inside = generalized winding number above this
  unanchored: drop                # tissue pieces no bone holds (at fewer than 3 points off a line): drop them (a warning counts them) or keep them

simulate:
  mu: 1.0                         # shape-targeting stiffness
  attachment_weight: 100.0        # bone attachment stiffness kappa = attachment_weight * mu * h
  rtol: 1.0e-6                    # forward stop: ||grad E|| <= rtol ||grad E(rest)||
  max_iter: 2000                  # forward iteration cap (non-converged frames are an error)
  anderson: 10                    # Anderson history size (0: plain Projective Dynamics)
  adjoint_rtol: 1.0e-6            # backward stop: ||H lam - g|| <= adjoint_rtol ||g||
  adjoint_max_iter: 500           # CG cap (and MINRES's where CG stops short) before the direct solve
  polar_tol: null                 # error bound of the polar rotations (null: rtol / 100)
  backend: auto                   # sparse Cholesky: auto (CHOLMOD on CPU if installed, else cholespy)

project_blendshapes:
  smoothness: 0.0                 # temporal smoothness between consecutive frames [mm^2 per unit weight^2]
  tol: 1.0e-10                    # stop: projected-gradient step <= tol (blendweight units)
  max_iter: 50000                 # solver iteration cap (not converging is an error)

pretrain_mapping:
  width: 64                       # hidden units per layer of the mapping MLP
  depth: 3                        # hidden layers
  activation: silu                # smooth hidden activation: silu, tanh or softplus
  linear_skip: true               # linear term in the MLP (the affine part of the map)
  steps: 2000                     # Adam steps
  lr: 3.0e-3                      # initial learning rate (cosine decay to lr_final)
  lr_final: 1.0e-4                # learning rate at the last step
  elastic_weight: 0.05            # lambda_e of Eq. 2
  n_samples: 2048                 # interior samples per step (N_e)
  resample_every: 100             # fresh interior samples every this many steps
  boneless_shell_depth_mm: 15.0   # without bones: samples within this depth under the skin [mm]
  winding_threshold: 0.5          # inside = generalized winding number above this
  eval_samples: 20000             # fresh interior samples for the report
  log_every: 200                  # loss line in the log every this many steps

synth:
  seed: 0                         # master seed of the synthetic data set
  n_expressions: 20               # K blendweights / static expressions (ARKit-like names)
  identities:                     # names of the synthetic identities
    train: [id0, id1, id2, id3, id4, id5]
    heldout: [id6, id7]
  n_train_frames: 600             # performance frames per identity for training (12 sequences of 50 frames: 4 min)
  n_test_frames: 100              # held-out performance frames per identity
  sequence_frames: 50             # frames per performance sequence
  fps: 2.5                        # frame rate of the performances [1/s]: a temporal subsample, so few frames show many expression combinations (CSWL 0.696x the rig vs 0.719x at 5 fps)
  events_per_second: 5.0          # expression events (smooth bumps, peak 0.6-1) per second: several overlap
  event_seconds: 1.0              # mean duration of an event [s]
  noise_mm: 0.05                  # Gaussian capture noise per coordinate [mm]
  interpenetration_fraction: 0.05 # fraction of performance frames with the lower lip pushed into the upper
  interpenetration_depth_mm: 0.8  # how far [mm]
  face_vertices: 3000             # template face size (vertices)
  bone_vertices: 800              # template skull / mandible size (vertices each)
  lip_gap_mm: 0.7                 # mouth slit at rest [mm] (below sim_spacing_mm)
  contour_grid_mm: 1.5            # contour grid of the template surfaces [mm]
  sim_spacing_mm: 6.5             # lattice of the ground-truth simulation [mm] (~2.4-3.2k hexes)
  voxel_subsamples: 4             # voxelization samples per cell and axis
  rtol: 1.0e-6                    # forward stop of the ground-truth solves
  max_iter: 2000                  # iteration cap of the ground-truth solves
  anderson: 10                    # Anderson history of the ground-truth solves
  attachment_weight: 100.0        # bone attachment stiffness (as simulate.attachment_weight)
  batch: 2                        # frames solved together (warm start extrapolated from the previous ones)
  identity_scale: 1.0             # amplitude of the identity deformations
  style_strength: 1.0             # amplitude of the per-identity style perturbations
  activation_max: 1.0             # saturation of muscle activations
  jaw_angle_max: 0.3              # saturation of the jaw opening [rad]
  protrusion_max_mm: 3.0          # saturation of the jaw protrusion [mm]
  muscle_radius_mm: 9.0           # muscle tube radius [mm]
  muscle_depth_mm: 4.0            # muscle depth under the skin [mm]
  # held-out id6 (evaluation): a transfer target in two training styles through its own lattice and mapping, and
  # its blendweights a retargeting source onto two training identities
  transfer_pairs: [[id0, id1], [id1, id0], [id6, id0], [id6, id1]]  # [target, source]: target geometry, source style
  retarget_pairs: [[id0, id1], [id1, id0], [id0, id6], [id1, id6]]  # [target, source]: target geometry+style, source blendweights
  pair_frames: 50                 # transfer/retarget truth on the first 50 test frames
  contact_sheet: true             # render capture/contact_sheet.png
  contact: {}                     # IPC at the truth's lips where the contact-free equilibrium intersects (ContactConfig fields; null: none)

imported:                         # identities from real data (workflow/configs/ict.yaml has an example)
  train: {}                       # name: {source: ict, coefficients: FILE|[...], recordings: [CSV, ...]} or {source: capture, folder: DIR}
  heldout: {}

import_ict:                       # physface import-ict (ICTConfig) and where the data sets are
  facekit: ""                     # ICT-FaceKit's FaceXModel folder
  bones: ""                       # the ArtiSynth jaw bones folder (maxilla, cranium, jaw, coarse_alignment_to_ict.json)
  fps: 10.0                       # frame rate of the performance frames (the 60 fps recordings subsampled)
  max_frames_per_recording: 200   # at most this many frames of each recording
  test_recordings: 1              # the last this many recordings of an identity are its test split
  lip_band_mm: 6.0                # lip mask: within this distance of the mouth's boundary loop (shrunk if it self-intersects)
  bone_margin_mm: 2.0             # least tissue depth over a fitted bone vertex

fit_lattice:                      # per training frame the lattice that meets the capture and the bones
  face_weight: 10.0               # face constraint per vertex [mu h] (1: 0.26 mm fit, 10: 0.10, 100: 0.074 = noise)
  bone_weight: 1000.0             # bone constraint per vertex [mu h] (>= simulate.attachment_weight)
  rtol: 1.0e-4                    # stop of the as-rigid-as-possible solve
  max_iter: 1000                  # iteration cap (not converging is an error)
  anderson: 10                    # Anderson history
  batch: 16                       # frames solved together
  backend: auto                   # sparse Cholesky backend

train_actuation:
  steps: 40                       # end-to-end steps at most (after the regression; the early stop may end sooner)
  lr: 3.0e-5                      # Adam learning rate of the end-to-end steps (3e-4 raised validation 0.279 -> 0.291)
  lr_final: 1.0e-5                # learning rate at the last step
  lr_lipschitz_scale: 1.0         # learning rate of the Lipschitz bounds c_i relative to the rest
  identities_per_step: 2          # identities in one step's batch
  frames_per_identity: 2          # frames per identity in one step's batch
  w_normal: 1.0                   # normal term of Eq. 4
  w_act: 0.01                     # lambda_act (Eq. 5, 7)
  w_lip: 1.0e-6                   # lambda_lip (Eq. 6, 7)
  w_jaw: 1.0                      # jaw supervision by the tracked mandible (mandible point distance, mm)
  jaw_frames: 64                  # frames of every identity in the jaw term each step (no simulation needed)
  jaw_points: 512                 # mandible points in the jaw term
  act_samples: 2048               # Gauss points per frame in the actuation regularizer
  val_sequences: 1                # validation: the last sequence of every identity's training capture (held out)
  val_frames: 10                  # validation frames simulated per identity (evenly strided)
  val_every: 20                   # steps between validations
  patience: 3                     # early stop after this many validations without a 0.5% gain (best model kept)
  min_improvement: 0.005          # relative gain that counts as a new best
  fit_steps: 1000                 # physics-informed start: regression onto A* = S(F) (validation 0.2602 at 1000 vs 0.2676 at 400)
  fit_val_every: 0                # validations during the regression (0: at its end only)
  fit_lr: 3.0e-3                  # learning rate of the regression at its start (cosine decay)
  fit_loss: frobenius             # regression loss (force: one frame reproduced to 0.303 mm vs 0.309, 5x the cost)
  fit_frames: 8                   # training frames per identity and regression step
  fit_points: 2048                # Gauss points per identity and regression step
  fit_min_stretch: 0.2            # clamp of the principal stretches of A*
  fit_max_stretch: 5.0
  expression_basis: true          # start from the identity's rig: actuation and jaw bases of its expressions (0.279 vs 0.770 mm)
  kernel_mixing: true             # the basis' mixing weights from a kernel ridge map of each identity's frames (validation 0.2205 vs 0.2555 mm; test 0.725x the rig vs 0.862x)
  displacement_scale_mm: 10.0     # displacement variant: output scale [mm]
  checkpoint_every: 50            # steps between checkpoints
  log_every: 10                   # steps between loss lines
  network:                        # constraint generator sizes (NetworkConfig)
    style_dim: 16
    code_width: 64
    width: 64
    depth: 4
    omega0: 30.0
    input_scale_mm: 100.0
    grid_resolution: 0            # learned canonical feature grid (48: validation 0.818 vs 0.843 mm after 300 fit steps)
    grid_features: 8
    expression_heads: false       # K + 1 fields mixed by b (without the basis 0.771 vs 0.877 mm; with it 0.2788 vs 0.2773)
    basis_mixing: true            # MLP mixing weights of the basis (validation 0.2555 vs 0.2582 mm, 1000 fit steps, 600-frame captures)
    basis_components: 40          # basis rows from the training frames' A* (with kernel_mixing; offline 0.2013 vs 0.2007 mm with 80 on id1)
  simulate:                       # simulator settings while training (SimConfig)
    rtol: 1.0e-5
    adjoint_rtol: 1.0e-5

finetune_contact:                 # fine-tuning of experiments.infer.model with IPC in the loop (Fig. 16)
  steps: 20                       # optimizer steps
  lr: 1.0e-4                      # Adam learning rate at the start (cosine decay)
  lr_final: 1.0e-5                # learning rate at the last step
  identities_per_step: 2          # identities in one step's batch
  frames_per_identity: 2          # frames per identity in one step's batch
  checkpoint_every: 5             # steps between checkpoints
  log_every: 1                    # steps between loss lines
  val_frames: null                # validation frames per identity, each an IPC solve (null: train_actuation's)
  contact: null                   # ContactConfig of the training solves (null: the infer section's)

infer:
  batch: 8                        # frames solved together without contact
  contact:                        # IPC settings (ContactConfig)
    dhat_mm: 0.2
    friction: 0.0
    max_iter: 400                 # Newton iterations per frame at most (100 left one friction frame of id0 at 2.5 fps unconverged; 400 converges it)
  paralysis_strength: 1.0         # actuation blend to identity inside a paralysis region
  allow_unconverged: false        # keep IPC frames that miss the contact tolerance (recorded) instead of stopping
