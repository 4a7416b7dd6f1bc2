# Two entry points for a fresh machine: `make test` and `make demo`.
# Both create .venv when it is missing (torch==2.13.0 first, the CPU build on disk),
# then install the package with its test extras; both are idempotent.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out
RUNS ?= runs
DEMO := latitude_edge/assets/demo

.PHONY: venv test demo demo-assets clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test,export]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q --durations=15

# The demo flies the embedded default (latitude_edge/assets/demo/). Until those assets are built
# (make demo-assets), it renders the seed-0 synthetic-city survey instead and says where.
demo: $(STAMP)
	@if [ -f $(DEMO)/manifest ]; then \
	  $(BIN)/latitude-edge demo --report $(OUT)/demo; \
	else \
	  echo "demo assets are not built yet ($(DEMO)/manifest missing; see make demo-assets):"; \
	  echo "rendering the seed-0 synthetic-city survey instead"; \
	  rm -rf $(OUT)/survey-seed0 && $(BIN)/latitude-export synth --seed 0 --preset default --out $(OUT)/survey-seed0; \
	fi

# Rebuilds the demo map from scratch: survey, test flight, video (bench refine-vs-track), Mega-NeRF cells, tile pack.
# Since session 24 the map is edge-grid cells (a hash grid beside the positional encoding) with one appearance row per
# survey line, trained on every pixel for 48 000 steps per cell, 30 % of the batches band-truncated at a kept fraction
# drawn towards TDLF's first mask (--band-truncation-power 2), so that TDLF converges from its 40 % mask
# (docs/results/demo-map/README.md). The four cells train two at a time in two worker processes (--workers 2).
# Then the demo regressor on that map, with the settings it was built with (docs/results/demo-regressor/), and the
# assets' manifest (the SHA-256 of every file the demo flies on).
demo-assets: $(STAMP)
	rm -rf $(RUNS)/survey-seed0 $(RUNS)/testflight-seed0 $(RUNS)/demo-map-ckpt $(DEMO)/map
	$(BIN)/latitude-export synth --seed 0 --preset default --out $(RUNS)/survey-seed0
	$(BIN)/latitude-export synth --seed 0 --preset default --kind test-flight --like $(RUNS)/survey-seed0 --out $(RUNS)/testflight-seed0
	rm -rf $(RUNS)/video-demo-seed0 && $(BIN)/latitude-export synth --seed 0 --preset default --kind video --like $(RUNS)/survey-seed0 --out $(RUNS)/video-demo-seed0
	$(BIN)/latitude-export train-nerf --data $(RUNS)/survey-seed0 --grid 2 2 --profile edge-grid --appearance capture-group \
	  --out $(RUNS)/demo-map-ckpt --iterations 48000 --batch-rays 512 --lr 5e-3 --depth-guided 4 4 --precision auto \
	  --assign-samples 64 --threads 2 --workers 2 --eval-every 6000 --checkpoint-every 3000 --samples 64 64 \
	  --band-truncation 0.3 --band-truncation-power 2
	$(BIN)/latitude-export pack --checkpoint $(RUNS)/demo-map-ckpt --out $(DEMO)/map --tile-size 200
	cp $(RUNS)/demo-map-ckpt/report.md $(RUNS)/demo-map-ckpt/report.json $(RUNS)/demo-map-ckpt/val_views.png \
	  $(RUNS)/demo-map-ckpt/curves.png docs/results/demo-map/
	rm -rf $(RUNS)/demo-regressor-ckpt
	OMP_NUM_THREADS=1 $(BIN)/latitude-export train-regressor --data $(RUNS)/survey-seed0 --map $(DEMO)/map --out $(RUNS)/demo-regressor-ckpt \
	  --profile edge --norm batch --input-size 120x60 --epochs 160 --lr 1e-3 --lr-final 1e-5 --threads 1 --aug-height-m 60 --aug-width-m 60 \
	  --aug-theta-deg 15 --aug-views-per-pose 3 --aug-refresh-every 40 --aug-render-scale 0.25
	$(BIN)/latitude-export onnx --checkpoint $(RUNS)/demo-regressor-ckpt/regressor.safetensors --out $(DEMO)/regressor.onnx
	mkdir -p docs/results/demo-regressor/training
	cp $(RUNS)/demo-regressor-ckpt/report.md $(RUNS)/demo-regressor-ckpt/report.json $(RUNS)/demo-regressor-ckpt/loss.png \
	  docs/results/demo-regressor/training/
	$(BIN)/latitude-edge demo --write-manifest

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
