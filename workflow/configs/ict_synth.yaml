# Synthetic identities with ground truth on a real head: the generator's template is an ICT-FaceKit identity (the
# FaceKit's sample coefficients) with ArtiSynth's bones fitted into it, so its muscles, styles, truth and pair
# truth live on ICT geometry, and Table 1, style transfer and retargeting are scored against that truth.
#   snakemake --cores 2 --configfile workflow/configs/ict_synth.yaml --directory RUN_DIR            (the default DAG)
#   snakemake --cores 2 --configfile workflow/configs/ict_synth.yaml --directory RUN_DIR -- table1  (Table 1)
# The data paths below are relative to RUN_DIR (here a folder beside the shared data set); edit them to where
# ICT-FaceKit's FaceXModel folder and the ArtiSynth jaw bones are.
synth:
  template:
    source: ict
    facekit: ../shared/data/ict_facekit/FaceXModel
    bones: ../shared/data/artisynth_jaw_bones
    coefficients: ../shared/data/ict_facekit/sample_identity_coeffs.json
    rest_jaw_open: 0.15           # the lips parted at rest (closed FaceKit lips glue in the truth lattice)
  identities:                     # 6 training + 2 held-out identities, deformations of the ICT head
    train: [id0, id1, id2, id3, id4, id5]
    heldout: [id6, id7]
  n_train_frames: 300             # 6 sequences of 50 frames: the head's 14,062 vertices are 4.7x the procedural face's
  sim_spacing_mm: 10.0            # the truth lattice on the ICT head (~6k hexes; 12 mm: 3.7k)
  muscle_radius_mm: 12.0          # the muscles' tubes wider than the procedural 9 mm on this 1.58x larger head (14 mm
                                  # made some multi-expression frames stall above the 1e-6 stop, with inverted hexes)

voxelize:
  spacing_mm: 10.0                # the learned stages' lattice, as on the imported ICT heads (workflow/configs/ict.yaml)

infer:
  allow_unconverged: true         # as workflow/configs/ict.yaml: frames that miss the contact tolerance are kept
  contact:                        # and counted; a whole head moves several mm per frame: a 5 mm step cap
    max_step_mm: 5.0
    max_iter: 200
