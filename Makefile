# Tensegrity QD — every target sets up what it needs first (tools/setup.sh is idempotent).
SHELL := /bin/bash
ARGS ?=

.PHONY: setup test lint demo navigate bench clean help

help:
	@echo "make demo   run the paper's experiment on the simulated lab (ARGS='--full' etc., see README)"
	@echo "make navigate  drive the simulated robot to goals with a repertoire, live (ARGS='--goals 0.3,0.1' etc.)"
	@echo "make test   set up if needed, then ruff, mypy and the whole pytest suite"
	@echo "make lint   ruff and mypy only"
	@echo "make bench  print the benchmark figures (quick mode)"
	@echo "make setup  venv + dependencies + colcon build (idempotent)"
	@echo "make clean  remove build/, install/, log/ (keeps .venv)"

setup:
	@bash tools/setup.sh

test: setup
	@bash tools/test.sh $(ARGS)

lint: setup
	@bash tools/test.sh --lint-only

demo: setup
	@bash tools/demo.sh $(ARGS)

navigate: setup
	@bash tools/navigate.sh $(ARGS)

bench: setup
	@bash tools/bench.sh $(ARGS)

clean:
	rm -rf build install log log-colcon-build.txt .tqd-env.sh
