# A real-data reproduction: three ICT-FaceKit identities driven by Live Link Face recordings.
#   snakemake --cores 2 --configfile workflow/configs/ict.yaml --directory RUN_DIR
# The data paths below are relative to RUN_DIR (here a folder beside the shared data set); edit them to where
# ICT-FaceKit's FaceXModel folder, the ArtiSynth jaw bones and the Live Link recordings are.
synth:
  identities:
    train: []
    heldout: []
  transfer_pairs: []
  retarget_pairs: []

imported:
  train:
    ict0: {source: ict, coefficients: ../shared/data/ict_facekit/sample_identity_coeffs.json, recordings: &recs [../shared/data/neurosync_livelink_arkit/Angry_MySlate_164_iPhone_cal.csv.gz, ../shared/data/neurosync_livelink_arkit/Fearful_MySlate_161_iPhone_cal.csv.gz, ../shared/data/neurosync_livelink_arkit/Happy_Happy.csv.gz]}
    ict1: {source: ict, coefficients: [1.5, -1.0, 0.5, 0.0, 1.0, -0.5, 0.0, 0.0, 0.0, 0.0], recordings: *recs}
    ict2: {source: ict, coefficients: [-1.5, 1.0, -0.5, 1.0, 0.0, 0.5, -1.0, 0.0, 0.0, 0.0], recordings: *recs}
  heldout: {}

import_ict:
  facekit: ../shared/data/ict_facekit/FaceXModel
  bones: ../shared/data/artisynth_jaw_bones
  fps: 5.0
  max_frames_per_recording: 60

voxelize:
  spacing_mm: 10.0

infer:
  allow_unconverged: true         # frames that miss the contact tolerance are kept and counted as unconverged
  contact:                        # a whole head moves several mm per frame: the 1 mm step cap of the synthetic faces
    max_step_mm: 5.0              # left ict0's friction frame 0 at 5.5e-4 after 100 iterations; 5 mm converged it
    max_iter: 200                 # in 37 (frame 1 in 15)
    dhat_mm: 0.05                 # the FaceKit head has 808 pairs within 0.2 mm at rest (closed eyelids, lips): the
                                  # default dhat 0.2 pushed them apart in every frame (ict1's face 0.21 mm off its no-IPC
                                  # solution, error 0.19 -> 0.35 mm); at 0.05, 0.01 mm off and 0 intersecting frames
    band_mm: null                 # the whole face: the FaceKit's mouth socket folds 18-49 mm behind the lip mask when the
                                  # jaw closes (ict2's friction example: 18 of 20 frames intersecting with a 20 mm band,
                                  # 0 of 6 with the whole face)

experiments:
  variants: [CSWL]
  cross_identity: []              # no synthetic truth: no style-transfer / retargeting scores
  infer:                          # IPC on the whole face of these heads takes 30-60 s per frame on 2 cores
    frames: 5                     # first test frames of the transfer, retarget and effect examples
    reconstruct_frames: 5         # first test frames reconstructed (with and without IPC, and fine-tuned)

train_actuation:                  # a short schedule (the default's 1000 regression steps took 41 min on these heads)
  fit_steps: 400
  steps: 20

finetune_contact:                 # every step and validation frame is an IPC solve on the whole face (20-80 s)
  steps: 3
  val_frames: 2                   # validation frames per identity (the default's 10: 30 IPC solves before step 1)
  checkpoint_every: 1
