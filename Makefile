# How people use the project. Every target creates .venv on first use (only python3 and make needed).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
HOST   ?= 127.0.0.1
PORT   ?= 8000

SERVICE_STAMP := $(VENV)/.service-installed
DEV_STAMP     := $(VENV)/.dev-installed

.PHONY: install test serve

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# The service's own, small dependency set (what the Docker image gets).
$(SERVICE_STAMP): requirements/service.txt | $(BIN)/python
	$(BIN)/pip install -q -r requirements/service.txt
	touch $@

# Everything: training, export, benchmarks, tests.
$(DEV_STAMP): requirements/service.txt requirements/dev.txt | $(BIN)/python
	$(BIN)/pip install -q -r requirements/dev.txt
	touch $@ $(SERVICE_STAMP)

install: $(DEV_STAMP)

test: $(DEV_STAMP)
	$(BIN)/python -m pytest -q

serve: $(SERVICE_STAMP)
	HOST=$(HOST) PORT=$(PORT) $(BIN)/python -m service
