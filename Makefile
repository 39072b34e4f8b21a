# Two entry points: `make run` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint format bench clean chromium compiler kernels mutation

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

# The tick's kernels compiled ahead of time into one extension (robots/_aot_kernels, a few
# minutes on a fresh machine, nothing when its sources have not changed): a service then
# starts at once and never loads numba or LLVM (docs/architecture.md §2). numba's pycc
# needs a C compiler and Python's headers.
kernels: $(STAMP) compiler
	$(BIN)/python -m controller.aot

compiler: $(STAMP)
	@if command -v cc >/dev/null 2>&1 && $(BIN)/python -c "import sysconfig, os, sys; \
		sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()['include'], 'Python.h')))"; then :; \
	elif [ "$$(id -u)" = 0 ]; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gcc python3-dev >/dev/null; \
	else \
		echo "Compiling the kernels needs a C compiler and Python's headers:" \
			"run 'sudo apt-get install gcc python3-dev'."; exit 1; \
	fi

run: $(STAMP) kernels
	$(BIN)/veer run

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# The browser tests drive Debian's Chromium through Playwright (no browser download).
chromium:
	@if command -v chromium >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ]; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	else \
		echo "The browser tests need Debian's chromium: run 'sudo apt-get install chromium'" \
			"(or set VEER_SKIP_BROWSER=1 to skip them)."; exit 1; \
	fi

test: lint chromium kernels
	$(BIN)/python -m pytest -q

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/python benchmarks/tick_latency.py

# Mutation testing of the safety-critical modules (configuration: setup.cfg [mutmut]).
# mutmut copies the project into mutants/ and resumes an interrupted run; `mutmut browse`
# or `mutmut show NAME` inspects a survivor. MUTATION_JOBS: parallel children.
MUTATION_JOBS ?= 2
mutation: $(STAMP)
	$(BIN)/python -m pip install -q mutmut==3.8.1
	$(BIN)/mutmut run --max-children $(MUTATION_JOBS)
	$(BIN)/mutmut results
	$(BIN)/mutmut export-cicd-stats
	cat mutants/mutmut-cicd-stats.json

clean:
	rm -rf $(VENV) out mutants
