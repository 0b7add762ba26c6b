# The two set-up commands (README): `make demo` runs the main job, `make test` the tests.
# Both create the pinned venv (.venv, Python 3.12) on first use.
VENV   ?= .venv
PY      = $(VENV)/bin/python
OUT    ?= build/demo
PYTEST_ARGS ?=
# The suite on both cores (pytest-xdist; each worker has its own ROS domains): TEST_WORKERS=0
# runs it in one process.
TEST_WORKERS ?= 2

.PHONY: venv demo test test-quick compile paper benchmark lock clean

venv: $(VENV)/.installed

$(VENV)/.installed: requirements.txt setup.py package.xml
	@test -x $(PY) || $$(scripts/find_python312) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	@# pip compiles every installed module's bytecode one file after another; compileall does
	@# it on every core (the venv 122 -> 101 s here, 2026-12-24). Not left to first import:
	@# under PYTHONDONTWRITEBYTECODE it would never be written, and every process would
	@# compile its imports from source again (a node's start 1.2 -> 2.6-3.9 s).
	$(PY) -m pip install --quiet --no-compile -r requirements.txt
	$(PY) -m compileall -q -j 0 "$$($(PY) -c 'import sysconfig; print(sysconfig.get_path("purelib"))')" > /dev/null
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(VENV)/COLCON_IGNORE  # its share/*/package.xml are not ours to build
	@touch $@

demo: venv
	bash scripts/run_demo $(OUT)

test: venv
	bash scripts/run_tests -n $(TEST_WORKERS) --dist worksteal $(PYTEST_ARGS)

test-quick: venv
	bash scripts/run_tests -n $(TEST_WORKERS) --dist worksteal -m "not slow" $(PYTEST_ARGS)

compile: venv
	$(VENV)/bin/compile_tables --config config/pendulum.yaml --out-dir $(OUT)/tables

paper: venv
	$(VENV)/bin/paper_check --out-dir $(OUT)/paper

benchmark: venv
	bash -c 'source scripts/ros_env.sh && benchmark'

lock: venv
	$(PY) scripts/lock_requirements.py requirements.txt

clean:
	rm -rf build install log $(OUT)
