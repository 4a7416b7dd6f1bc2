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

# Rebuilds the demo map from scratch: survey, test flight, video (bench refine-vs-track), Mega-NeRF cells (edge profile), a
# 6000-step band-truncated fine-tune of them (session 14: TDLF converges from its first, 40 % mask), tile pack.
# The training settings are the ones the committed map was built with (docs/results/demo-map/); since session 13 the
# four cells train two at a time in two worker processes (--workers 2: 1.5x the steps per second; the committed map was
# trained one cell after the other on two threads, so a rebuild differs from it in rounding and random draws only).
# Then the demo regressor on that map, with the settings it was built with (docs/results/demo-regressor/), and the
# assets' manifest (the SHA-256 of every file the demo flies on). Session 22's higher-PSNR candidate (edge-grid, one
# appearance row per survey line) is not the demo map: TDLF does worse on it (docs/results/demo-map/line-appearance/).
demo-assets: $(STAMP)
	rm -rf $(RUNS)/survey-seed0 $(RUNS)/testflight-seed0 $(RUNS)/demo-map-ckpt $(DEMO)/map
	$(BIN)/latitude-export synth --seed 0 --preset default --out $(RUNS)/survey-seed0
	$(BIN)/latitude-export synth --seed 0 --preset default --kind test-flight --like $(RUNS)/survey-seed0 --out $(RUNS)/testflight-seed0
	rm -rf $(RUNS)/video-demo-seed0 && $(BIN)/latitude-export synth --seed 0 --preset default --kind video --like $(RUNS)/survey-seed0 --out $(RUNS)/video-demo-seed0
	$(BIN)/latitude-export train-nerf --data $(RUNS)/survey-seed0 --grid 2 2 --profile edge --out $(RUNS)/demo-map-ckpt \
	  --iterations 26000 --batch-rays 512 --lr 5e-3 --depth-guided 8 8 --precision auto --pixels-per-image 30000 \
	  --assign-samples 64 --threads 2 --workers 2 --eval-every 2000 --checkpoint-every 2000 --samples 64 64
	rm -rf $(RUNS)/demo-map-ft-ckpt
	$(BIN)/latitude-export train-nerf --init-from $(RUNS)/demo-map-ckpt --data $(RUNS)/survey-seed0 --out $(RUNS)/demo-map-ft-ckpt \
	  --iterations 6000 --batch-rays 512 --lr 1e-3 --depth-guided 8 8 --precision auto --pixels-per-image 30000 \
	  --assign-samples 64 --threads 2 --workers 2 --eval-every 1000 --checkpoint-every 1000 --band-truncation 0.5
	$(BIN)/latitude-export pack --checkpoint $(RUNS)/demo-map-ft-ckpt --out $(DEMO)/map --tile-size 200
	mkdir -p docs/results/demo-map/base
	cp $(RUNS)/demo-map-ckpt/report.md $(RUNS)/demo-map-ckpt/report.json $(RUNS)/demo-map-ckpt/val_views.png \
	  $(RUNS)/demo-map-ckpt/curves.png docs/results/demo-map/base/
	cp $(RUNS)/demo-map-ft-ckpt/report.md $(RUNS)/demo-map-ft-ckpt/report.json $(RUNS)/demo-map-ft-ckpt/val_views.png \
	  $(RUNS)/demo-map-ft-ckpt/curves.png docs/results/demo-map/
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
