# The two commands of the README: `make demo` (set up and run the main job: the planner node
# on the bundled field scenario) and `make test` (set up and run the whole test suite).  Both (re)build .venv from
# requirements.txt only when it or the package metadata changed.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SHARED ?= ../shared
OUT ?= out

# The venv is the ROS prefix: ament index look-ups must search it.
export AMENT_PREFIX_PATH := $(abspath $(VENV))

.PHONY: venv demo solve-demo test bench paper-eval bags clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -r requirements.txt
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

demo: $(STAMP)
	$(BIN)/python -m nco2_ros.ros.tools.field_demo --out $(OUT)/field

solve-demo: $(STAMP)
	$(BIN)/nco2-solve --tsplib $(SHARED)/data/tsplib/berlin52.tsp --budget 3771 --pf 0.1 \
		--start 0 --goal 51 --rewards-seed 0 --method nco2 --as-iters 50 --seed 0 \
		--plot $(OUT)/berlin52_nco2.png

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python benchmarks/walk_speed.py
	$(BIN)/python benchmarks/node_latency.py

# The paper's evaluation (Table I and figures, ~40 min, resumable) into benchmarks/results/paper_eval.
paper-eval: $(STAMP)
	$(BIN)/python benchmarks/paper_eval.py

bags: $(STAMP)
	$(BIN)/python test/data/make_bags.py

clean:
	rm -rf $(VENV) build install log $(OUT) *.egg-info
