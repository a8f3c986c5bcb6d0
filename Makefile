# Two commands do all set-up on a fresh machine: `make run` and `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-$(shell cat requirements.lock pyproject.toml | sha256sum | cut -c1-12)
EPISODES ?= 20
WORKERS ?= 2

.PHONY: run test lint bench lock clean vulkan

$(STAMP): requirements.lock pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found: install Python 3.11 or pass PYTHON=..."; exit 2; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -r requirements.lock
	$(BIN)/pip install --quiet --no-deps -e .
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

# The main job: a small batch of recorded TTC and pomcpow (the toolkit's best planner) right turns,
# then their metrics table. The paper's POMCP is `--policy pomcp` (several times slower to run).
run: $(STAMP)
	rm -rf runs/demo-ttc runs/demo-pomcpow
	$(BIN)/intersect run --scenario right --policy ttc --episodes $(EPISODES) --seed 1 --workers $(WORKERS) --out runs/demo-ttc
	$(BIN)/intersect run --scenario right --policy pomcpow --episodes $(EPISODES) --seed 1 --workers $(WORKERS) --out runs/demo-pomcpow
	$(BIN)/intersect metrics runs/demo-ttc runs/demo-pomcpow

test: $(STAMP) vulkan
	$(BIN)/ruff check intersect recordings analysis cli tests scripts
	$(BIN)/pytest -q -n 2

# Software Vulkan for the headless-viewer test (skipped, with its reason, when it cannot install).
vulkan:
	@dpkg -s mesa-vulkan-drivers libvulkan1 >/dev/null 2>&1 || { command -v apt-get >/dev/null 2>&1 && \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1; } || \
	  echo "warning: could not install mesa-vulkan-drivers libvulkan1: the headless-viewer test will be skipped"

bench: $(STAMP)
	$(BIN)/intersect bench planner
	$(BIN)/intersect bench recording

lock:
	$(BIN)/pip freeze --exclude-editable > requirements.lock

clean:
	rm -rf $(VENV) runs
