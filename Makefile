# The README's two commands: `make demo` (the main job) and `make test`.
# Each sets itself up (scripts/setup.sh finds a Python >= 3.12 and fills .venv).
VENV := .venv
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl

.PHONY: setup demo test bench peers clean

setup:
	@scripts/setup.sh dev,sim,train

demo: setup
	$(VENV)/bin/cyberpilot demo $(ARGS)

# two steps: everything but the real-time tests, then those alone (scripts/test.sh)
test: setup
	@scripts/setup_test_tools.sh
	@scripts/test.sh $(PY) $(ARGS)

bench: setup
	@scripts/setup_peers.sh || echo "bench: a peer did not install; bench_sim's row for it says so" >&2
	$(PY) -m bench.run_all $(ARGS)

# the peer simulators bench_sim measures beside ours, each in its own venv under .venv-peers/
# (from PyPI; pybullet may build from source: minutes the first time). Not part of `make test`.
peers:
	@scripts/setup_peers.sh

clean:
	rm -rf $(VENV) .venv-peers .pytest_cache .hypothesis
