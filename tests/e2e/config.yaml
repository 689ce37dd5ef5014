# The tiny data set of CI (merged over the default config.yaml): 3 training + 1 held-out synthetic identity,
# K = 20, a few hundred hexes, 40 frames each, a few training steps of every Table 1 variant.
experiments:
  variants: [CSWL]
  single_identities: [id0]
  table1_seeds: [0, 1]
  variant_settings:
    displacement: {steps: 3, val_every: 2}

synth:
  identities: {train: [id0, id1, id2], heldout: [id3]}
  n_train_frames: 30
  n_test_frames: 10
  sequence_frames: 10
  fps: 15.0
  sim_spacing_mm: 12.0
  face_vertices: 1200
  bone_vertices: 400
  transfer_pairs: [[id0, id1], [id3, id0]]  # id3 held out: an unseen target in id0's style
  retarget_pairs: [[id0, id1], [id0, id3]]  # id3 held out: a retargeting source

voxelize:
  spacing_mm: 12.0

pretrain_mapping:
  steps: 150
  n_samples: 512
  eval_samples: 2000
  log_every: 50

train_actuation:
  steps: 3
  identities_per_step: 2
  frames_per_identity: 2
  checkpoint_every: 2
  log_every: 1
  fit_steps: 4
  fit_frames: 2
  fit_points: 256
  val_frames: 2
  val_every: 2
  network: {style_dim: 4, code_width: 16, width: 32, depth: 2, basis_components: 4}

finetune_contact:
  steps: 2
  frames_per_identity: 1
  checkpoint_every: 1
