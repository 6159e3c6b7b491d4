# One-command set-up: `make run` and `make test` create the venv, install the pinned
# dependencies, build the colcon workspace, then run the main job or every check.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
BIN := $(VENV)/bin
PKGS := rpgpe_common rpgpe_learner robot_sim_bridge psmove_bridge ball_tracker
PKG_SRC := $(shell find src -name '*.py' -o -name '*.xml' -o -name '*.yaml' -o -name 'setup.cfg' | sort)
export MUJOCO_GL ?= egl
export PYTHONHASHSEED ?= 0
RUN_DIR ?= runs/demo_$(shell date +%Y%m%d_%H%M%S)
# the learner's own default seed, not chosen by its outcome
SEED ?= 0
TRANSPORT ?= ros
# the method, and task parameters for --set: model (the learned model of issue 26, 16
# iterations of 5 trials; over seeds 0-14 its final mean policy holds the pole in 11 of 15:
# docs/investigations/model.md) or the paper's riwpgpe (40 iterations of 10 trials; over
# seeds 0-9, 4 of 10, seed 0 not among them: docs/investigations/stay.md), or any --method
METHOD ?= model
ifeq ($(METHOD),model)
ITERATIONS ?= 16
SET ?= trials=5
else
ITERATIONS ?= 40
SET ?=
endif
REPRO_ARGS ?=

.PHONY: venv build run test lint typecheck pytest bench reproduce clean

venv: $(VENV)/.installed
# each package's setup.py too: a package added to PKGS is installed into an existing venv
$(VENV)/.installed: requirements.txt $(addsuffix /setup.py,$(addprefix src/,$(PKGS)))
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet pip==26.3
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation $(addprefix -e src/,$(PKGS))
	touch $@

build: ros2_ws/install/.built
ros2_ws/install/.built: $(VENV)/.installed $(PKG_SRC)
	cd ros2_ws && PATH="$(abspath $(BIN)):$$PATH" ../$(BIN)/colcon --log-base log build --symlink-install --event-handlers console_cohesion- summary+
	touch $@

# The whole system over ROS on the simulator: sim_node, bridge_node and learner_node as
# separate processes, the cart-pole swing-up (METHOD), every episode recorded.
run: build
	$(BIN)/rpgpe learn --task cartpole --method $(METHOD) --transport $(TRANSPORT) \
	    --iterations $(ITERATIONS) --seed $(SEED) --run-dir $(RUN_DIR) \
	    $(addprefix --set ,$(SET))

lint: venv
	$(BIN)/ruff check src tests
	$(BIN)/ruff format --check src tests

typecheck: venv
	$(BIN)/mypy

pytest: build
	$(BIN)/pytest

test: build lint typecheck pytest

bench: build
	$(BIN)/rpgpe bench all

# The paper's experiments and the ablation (long: docs/results.md gives the time each took).
# REPRO_ARGS: e.g. "--engine ray --address HEAD:6379" to run the grids on a Ray cluster
reproduce: build
	$(BIN)/rpgpe reproduce ablation --seeds 5 --iterations 100 --out results/ablation_cartpole $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce ablation --task basketball --seeds 5 --iterations 30 --out results/ablation_basketball $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce trust --seeds 5 --iterations 100 --out results/trust $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce bound --seeds 5 --iterations 100 --out results/bound $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce dims --seeds 5 --iterations 100 --out results/dims $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce batch --seeds 5 --iterations 100 --out results/batch $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce wide_tuning --out results/wide_tuning $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce more_seeds --out results/more_seeds $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce batch5_peers --out results/batch5_peers $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce tuned_reuse --out results/tuned_reuse $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce stay --out results/stay $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce model --out results/model $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce model_choice --out results/model_choice $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce model_starts --out results/model_starts $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce model_more_starts --out results/model_more_starts $(REPRO_ARGS)
	for r in results/ablation_basketball/runs/L010_S010_*; do $(BIN)/rpgpe evaluate $$r --trials 50 --torque-noise 0.02; done
	$(BIN)/rpgpe reproduce fig4 --seeds 5 --iterations 100 --out results/fig4 $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce fig4 --variant paper --seeds 5 --iterations 100 --out results/fig4_paper $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce basketball --seeds 5 --iterations 40 --out results/basketball $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce basketball --variant paper --seeds 5 --iterations 80 --out results/basketball_paper $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce fig5 --seeds 5 --iterations 60 --out results/fig5 $(REPRO_ARGS)
	$(BIN)/rpgpe reproduce fig5 --variant paper --seeds 5 --iterations 60 --out results/fig5_paper $(REPRO_ARGS)

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log $(VENV)
