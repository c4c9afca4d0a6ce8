# The two commands of the README, and a few more. Each target sets itself up first.
.PHONY: demo leg-demo test bench setup ros2

demo: setup
	mkdir -p out
	.venv/bin/quadarm walk --mcu sim --gait trot --vx 60 --duration 5 --rrd out/walk.rrd

leg-demo: setup
	.venv/bin/quadarm leg demo --out-dir out

# The suite in pytest-xdist workers, one more than the cores (most tests wait on subprocesses, the
# bus or simavr: tests/conftest.py);
# tests marked xdist_group run in one worker. `make test PARALLEL=` runs it in one process;
# PYTEST_ARGS adds pytest options (make test PYTEST_ARGS="-x tests/test_bus.py").
PARALLEL ?= -n auto --dist loadgroup
test:
	@./scripts/setup --tests
	.venv/bin/python -m pytest $(PARALLEL) $(PYTEST_ARGS)

bench: setup
	.venv/bin/python benchmarks/ik.py
	.venv/bin/python benchmarks/latency.py
	.venv/bin/python benchmarks/recording.py
	.venv/bin/python benchmarks/secure.py
	.venv/bin/python benchmarks/walking.py
	.venv/bin/python benchmarks/firmware.py
	.venv/bin/python benchmarks/cpu.py

setup:
	@./scripts/setup

ros2:  # the extra quadarm[ros2] (quadarm ros2), kept in .venv from now on
	@./scripts/setup --ros2
