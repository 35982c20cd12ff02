"""Case study 2 of the paper (a plain Python package): the grid of training-set sizes x datasets
x models, each model's closed loop, as cached tasks on a dask.distributed cluster
(``sfc sweep --case-study 2``, :mod:`sfc_case_study2.cli`). The tasks call the project's
packages (sfc_training, sfc_experiments); this package only plans, runs, caches and tabulates."""
