# Every target does its own set-up: `make paper`, `make demo`, `make test` create .venv if needed.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: paper paper-quick demo test bench install clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# the CPU build of torch, pinned: an unpinned torch pulls a CUDA build of several GB
	$(PY) -m pip install -q -c constraints.txt torch==2.13.0
	# ray: the tests check that the grid's Ray launcher writes what the local one does;
	# envs: PettingZoo's MPE (mpe2), a task of recipes/train_team.py env=mpe_simple_spread
	$(PY) -m pip install -q -c constraints.txt -e ".[dev,ray,envs]"
	touch $(STAMP)

install: $(STAMP)

paper: $(STAMP)
	$(PY) recipes/paper.py

paper-quick: $(STAMP)
	$(PY) recipes/paper.py --config-name paper_quick

demo: $(STAMP)
	$(PY) recipes/demo.py

test: $(STAMP)
	$(PY) -m pytest -q

BENCH_STAMP := $(VENV)/.installed-bench

$(BENCH_STAMP): $(STAMP)
	$(PY) -m pip install -q -c constraints.txt -e ".[dev,bench]"
	# torchattacks declares torchvision (another torch build); its JSMA does not import it
	$(PY) -m pip install -q --no-deps "torchattacks==3.5.1"
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(PY) benchmarks/env_throughput.py --baseline smax
	$(PY) benchmarks/crafter_speed.py

clean:
	rm -rf $(VENV) outputs .pytest_cache .hypothesis
