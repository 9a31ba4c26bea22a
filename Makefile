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
$(DEV_STAMP): $(wildcard requirements/*.txt) | $(BIN)/python
	$(BIN)/pip install -q -r requirements/dev.txt
	touch $@ $(SERVICE_STAMP)

install: $(DEV_STAMP)

test: $(DEV_STAMP)
	$(BIN)/python -m pytest -q

serve: $(SERVICE_STAMP)
	HOST=$(HOST) PORT=$(PORT) $(BIN)/python -m service

# ----------------------------------------------------------------- export, OpenAPI, Docker
WEIGHTS ?= models/cffgn-synthetic.pt
ONNX    ?= models/cffgn-synthetic.onnx
IMAGE   ?= cffgn-service:latest

.PHONY: export openapi docker service-venv-test

# Checkpoint -> ONNX next to it, with the parity check (fails above 1e-4).
export: $(DEV_STAMP)
	$(BIN)/python -m export --weights $(WEIGHTS) --out $(ONNX)

# Rewrite the committed OpenAPI document from the app (a test fails when they differ).
openapi: $(DEV_STAMP)
	$(BIN)/python -m service.spec --out openapi/openapi.json

# Needs a Docker engine (none on our machines: the tests lint the Dockerfile instead).
docker:
	docker build -f docker/Dockerfile -t $(IMAGE) .

# The service tests in a fresh venv made from requirements/service.txt + pytest + httpx only.
service-venv-test: $(DEV_STAMP)
	$(BIN)/python -m pytest -q tests/test_service_venv.py

# ----------------------------------------------------------------- training and evaluation
CONFIG  ?= training/configs/cornell.toml
DATASET ?= cornell
ROOT    ?= data/cornell
SPLIT   ?= image
EPOCHS  ?= 30
SET     ?=
SCENES  ?= 4000
SEED    ?= 1

.PHONY: train evaluate ablation synthetic train-shipped finetune

# One model per test fold (5-fold tables); SET="epochs=50 data.0.root=/data/cornell" overrides the config.
train: $(DEV_STAMP)
	$(BIN)/python -m training.train --config $(CONFIG) --all-folds $(foreach s,$(SET),--set $(s))

# Per-fold accuracy (mean +- std) of the runs that `make train` wrote, with report.md/json and a figure;
# OBJECTS=FILE names each image's object (z.txt format) for the per-object table and intervals.
evaluate: $(DEV_STAMP)
	$(BIN)/python -m training.evaluate --weights $(or $(RUN),runs/cornell-$(SPLIT)) --dataset $(DATASET) \
		--root $(ROOT) --split $(SPLIT) --report $(or $(RUN),runs/cornell-$(SPLIT))/report \
		$(if $(OBJECTS),--objects $(OBJECTS))

# The variants of Tables 3 and 4 under one budget.
ablation: $(DEV_STAMP)
	$(BIN)/python -m training.ablation --config $(CONFIG) --root $(ROOT) --epochs $(EPOCHS) --split $(SPLIT) \
		--out runs/ablation-$(SPLIT)

# Synthetic scenes in Cornell's format, and the shipped model trained on them (see models/README.md).
synthetic: $(DEV_STAMP)
	$(BIN)/python -m training.synthetic --out data/synthetic --n $(SCENES) --seed $(SEED) \
		--contact-sheet data/synthetic-sheet.png

# Three stages: from scratch (runs/synthetic); 13 fine-tunes of it with the depth tilt, the colour cast
# and one variation each (runs/soup/NAME; training/configs/synthetic-soup.toml), averaged into
# runs/soup/mean; 4 fine-tunes of that with SiLU for Mish (runs/silu-soup/NAME;
# training/configs/synthetic-silu-soup.toml), averaged into models/cffgn-synthetic.{pt,json} and
# -metrics.jsonl; then exported (models/README.md). Members already trained are kept. SET overrides
# stage 1 only (the later stages read runs/synthetic/best.pt, runs/soup/mean.pt and data/synthetic).
train-shipped: $(DEV_STAMP)
	$(BIN)/python -m training.train --config training/configs/synthetic.toml $(foreach s,$(SET),--set $(s))
	$(BIN)/python -m training.soup --recipe training/configs/synthetic-soup.toml --out runs/soup/mean
	$(BIN)/python -m training.soup --recipe training/configs/synthetic-silu-soup.toml --out models/cffgn-synthetic
	$(MAKE) export

# The shipped model fine-tuned on your own labelled images (ROOT: a Cornell-format folder) for a few
# CPU epochs: runs/finetune/best.pt, not the shipped model. SET="epochs=6 lr=1e-4" overrides the config.
finetune: $(DEV_STAMP)
	@if [ "$(origin ROOT)" = file ]; then echo "error: make finetune needs ROOT=DIR (a Cornell-format folder)" >&2; exit 2; fi
	$(BIN)/python -m training.train --config training/configs/finetune.toml --set data.0.root=$(ROOT) \
		$(foreach s,$(SET),--set $(s))

# ----------------------------------------------------------------- benchmarks, reliability, the page's browser
.PHONY: bench bench-quick profile reliability browser page-figure

# Model only, pipeline stages and HTTP end to end; tables on the terminal, bench/results/bench-full.{json,png}.
bench: $(DEV_STAMP)
	$(BIN)/python -m bench

bench-quick: $(DEV_STAMP)
	$(BIN)/python -m bench --quick

# Where onnxruntime spends an inference (enable_profiling): kernel table of the shipped model (or MODEL=FILE)
# and the latency at each graph optimisation level, in bench/results/profile-<model>.md.
profile: $(DEV_STAMP)
	$(BIN)/python -m export.profile $(if $(MODEL),--model $(MODEL))

# The reliability suite at full length (60 s of load, more schemathesis examples); `make test` runs it short.
reliability: $(DEV_STAMP)
	CFFGN_RELIABILITY=long $(BIN)/python -m pytest -q tests/test_reliability.py

# docs/page.png: the page test's screenshot of the bundled example with the shipped model.
page-figure: $(DEV_STAMP) browser
	$(BIN)/python -m pytest -q tests/test_page.py
	cp tests/artifacts/page-example.png docs/page.png

# Chromium + chromedriver for the page test (tests/test_page.py skips, saying why, where this fails).
browser:
	@if [ -x /usr/bin/chromium ] && command -v chromedriver >/dev/null 2>&1; then :; \
	elif command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	  apt-get install -y -q chromium chromium-driver >/dev/null 2>&1 || \
	  { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium chromium-driver >/dev/null 2>&1; } || \
	  echo "browser: apt-get could not install chromium; the page test will skip"; \
	else echo "browser: no apt-get or not root; chromium not installed, the page test will skip"; fi

test: browser
