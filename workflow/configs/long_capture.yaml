# The default synthetic reproduction with twice the training frames per identity (24 sequences of 50 frames at
# the default 2.5 fps: 8 min of performance instead of 4), layered over config.yaml:
#   snakemake --cores 2 --configfile workflow/configs/long_capture.yaml --set-threads \
#       train_actuation=1 evaluate_model=1 --directory RUN_DIR -- results/all/evaluate/main/table1.csv
# The style's nonlinearity is what the learned model adds to the rig, and it is learned from which expressions a
# capture shows together. The first 12 sequences are the default data's (the same curves and clean truth), the
# validation sequence is the last of the 24; the test frames' clean truth and the pair truths are the default's
# (their capture noise and pushed-in lips are drawn anew). Measured with the former default of 5 fps (2 min of
# performance against 4; bench/RESULTS.md, "How much capture the style needs"), on a 2-core AMD EPYC VM: with 1150
# training frames instead of 550 the bound of a kernel map with the exact physics falls from 0.61-0.69x of the
# linear rig to 0.56-0.59x on validation, and CSWL from nothing reaches 0.671x of the rig's test error against
# 0.719x, in 84.7 min wall (the generator's solves, the lattice fits and the inversions of twice the frames;
# CSWL's training 15.6 min, 9.8 GB). Not rerun at 2.5 fps.
synth:
  n_train_frames: 1200
