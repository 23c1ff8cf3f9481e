.PHONY: setup lint test test-all demo bench

setup:
	bash scripts/setup.sh

# ruff over the whole tree.
lint: setup
	.venv/bin/ruff check .

# ruff, then the fast CPU test suite: exactly what CI runs (.ci/run).
test: lint
	HF_HUB_OFFLINE=1 MUJOCO_GL=egl .venv/bin/python -m pytest -q -m "not slow" --durations=15

# Everything, the long CLI runs included.
test-all: setup
	HF_HUB_OFFLINE=1 MUJOCO_GL=egl .venv/bin/python -m pytest -q

# Record a small sim dataset, train awm_vla, evaluate it with lerobot-eval, print a rationale.
demo: setup
	HF_HUB_OFFLINE=1 MUJOCO_GL=egl bash examples/demo.sh

bench: setup
	HF_HUB_OFFLINE=1 MUJOCO_GL=egl .venv/bin/python benchmarks/bench_policy_overhead.py
