# The software of every rule, for `snakemake --use-conda` (e.g. on a cluster without a prepared venv):
# the physface package of this checkout (pip resolves the path relative to this file) with its dependencies.
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - suitesparse
  - pip:
      - torch==2.13.0
      - -e ../..
      - scikit-sparse>=0.4.12,<0.5
