# A shorter Table 1 on the ICT head, layered over ict_synth.yaml (2 cores, one session):
#   snakemake --cores 2 --configfile workflow/configs/ict_synth.yaml workflow/configs/ict_synth_short.yaml \
#       --directory RUN_DIR -- table1
# What it cuts, against ict_synth.yaml: one seed instead of two (no spread), one single-identity model of each kind
# (id0) instead of three, 40 test frames instead of 100 (20 for the pairs), and the short training schedule of
# workflow/configs/ict.yaml (400 regression steps, at most 20 end-to-end steps).
synth:
  n_test_frames: 40
  pair_frames: 20

experiments:
  table1_seeds: [0]
  single_identities: [id0]

train_actuation:
  fit_steps: 400
  steps: 20
