# The README's two commands: `make demo` (the main job) and `make test` (every test).
# Each creates .venv/ from requirements.txt on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

.PHONY: demo test bench bench-quick figures clean sros2

# colcon-core requires pytest-rerunfailures (only for `colcon test --retest-until-pass`,
# which is never used here): it is removed, so that no test can be retried.
$(STAMP): requirements.txt setup.py package.xml Makefile
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -r requirements.txt
	$(BIN)/pip uninstall --quiet --yes pytest-rerunfailures
	$(BIN)/pip install --quiet --no-deps -e .
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p out
	rm -rf out/mission_bag
	$(BIN)/subdive mission --depth 100 --bag out/mission_bag --plot out/mission.png

# Two tests at a time (pytest-xdist): the multi-process tests wait on DDS and on the wall
# clock for half their time, and each test has a DDS domain of its own (test/domain_slices.py).
# worksteal: a worker that runs out takes queued tests from the other (test/conftest.py).
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist worksteal --durations=25 test

# Every benchmark at its default size (under 10 minutes in all), or each with --quick (CI);
# a script that misses a target exits 1: the others still run, and make fails at the end.
bench: $(STAMP)
	failed=; for script in bench/bench_*.py; do echo "== $$script"; \
	  $(BIN)/python $$script || failed="$$failed $$script"; done; \
	test -z "$$failed" || { echo "missed a target:$$failed"; exit 1; }

bench-quick: $(STAMP)
	failed=; for script in bench/bench_*.py; do echo "== $$script --quick"; \
	  $(BIN)/python $$script --quick || failed="$$failed $$script"; done; \
	test -z "$$failed" || { echo "missed a target:$$failed"; exit 1; }

clean:
	rm -rf $(VENV) build install log out

# The README's figures, regenerated from the commands that make them.
figures: $(STAMP)
	mkdir -p docs
	$(BIN)/subdive simulate --depth 100 --linear --plot docs/maneuver_100m.png
	$(BIN)/subdive montecarlo --runs 1000 --plot docs/montecarlo.png
	$(BIN)/subdive compare --plot docs/compare_u.png
	$(BIN)/subdive replan --plot docs/replan.png
	$(BIN)/subdive montecarlo --robustness --runs 200 --plot docs/robustness.png

# The DDS-Security middleware the SROS2 tests run on (test/test_sros2.py): Fast DDS with
# -DSECURITY=ON and rmw_fastrtps rebuilt against it, from ../shared/third_party, into a
# cache outside the repository that each machine builds once (scripts/sros2_build.sh);
# and sros2, whose API the keystore script (scripts/subdive_keystore) uses.
THIRD_PARTY ?= $(abspath ../shared/third_party)
SROS2_TARBALL := $(THIRD_PARTY)/sros2-0.13.0.tar.gz

sros2: $(VENV)/.sros2
	SUBDIVE_THIRD_PARTY=$(THIRD_PARTY) scripts/sros2_build.sh $(VENV)

$(VENV)/.sros2: $(STAMP) $(SROS2_TARBALL)
	$(BIN)/pip install --quiet --no-deps "sros2 @ file://$(SROS2_TARBALL)#subdirectory=sros2"
	touch $@
