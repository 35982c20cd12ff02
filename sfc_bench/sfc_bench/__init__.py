"""The project's benchmarks, outside the runtime packages: ``sfc bench`` (:mod:`sfc_bench.runner`)
runs them and prints ``name: value unit`` lines; each module also runs alone
(``python -m sfc_bench.mpc``). No node imports this package."""
