# sfc -- the two commands: `make demo` (the main job) and `make test` (the tests).
SHELL := /bin/bash
ENV := source scripts/env.sh &&
PYTEST := $(ENV) python -m pytest

.PHONY: setup setup-runtime build ros2cli demo case-study-2 lint test test-all bench bench-quick clean

setup:            ## venv + every pinned dep (runtime + requirements-dev.txt: torch, tests) + ROS wheel fixes + colcon build (idempotent)
	bash scripts/setup.sh

setup-runtime:    ## the same with the runtime's deps only (requirements.txt: no torch, no test tools); a full setup covers it
	bash scripts/setup.sh --runtime

build: setup

demo: setup-runtime  ## the main job: the paper's case study 1 in closed loop through ROS topics, then its open- vs closed-loop tracking
	$(ENV) bin/sfc sweep --case-study 1
	$(ENV) bin/sfc sweep --scenario tracking --compare-open-loop --models nn

case-study-2: setup  ## the paper's case study 2 (training-set size) on Dask, ~10 min here
	$(ENV) bin/sfc sweep --case-study 2

ros2cli: setup    ## the real ROS 2 command line / launch for the tests, into .ros2cli/ (where its sources are; else nothing)
	bash scripts/ros2cli.sh

lint: setup       ## ruff over the whole repository (ruff.toml)
	$(ENV) ruff check .

test: setup lint ros2cli  ## lint, then the default test suite (its wall time: README, Tests)
	$(PYTEST) -q

test-all: setup ros2cli  ## every test, the slow ones included
	$(PYTEST) -q -m "slow or not slow"

bench: setup      ## every benchmark, one 'name: value unit' line per figure, merged into docs/bench_results.csv
	$(ENV) bin/sfc bench

bench-quick: setup
	$(ENV) bin/sfc bench --quick

clean:
	rm -rf ros_ws/build ros_ws/install ros_ws/log .venv/.sfc-stamps .ros2cli
