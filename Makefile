# warpick: `make demo` runs the main job on the bundled parts, `make test` runs the test suite.
# Each creates .venv when it is missing (torch's CPU build first, then warpick with its test extra).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python

# Every cache lives in git-ignored folders of the checkout, so reruns and CI reuse them.
export WARP_CACHE_PATH   ?= $(CURDIR)/.cache/warp
export WARPICK_CACHE_DIR ?= $(CURDIR)/.cache/warpick
export MPLCONFIGDIR      ?= $(CURDIR)/.cache/matplotlib

.PHONY: demo ranker bundle-ranker ranker-onpolicy ranker-checked results test parts random-parts clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[test]"
	touch $@

DEMO_PARTS := data/parts/hex_prism.obj data/parts/hex_nut.obj data/parts/l_bracket.obj data/parts/pipe_tee.obj
WARPICK    := $(VENV)/bin/warpick
DEMO       := out/demo

# The main job, end to end on the bundled parts (about 6-7 minutes on 2 cores): decompose the demo parts,
# simulate a small data set on stacked bins (a share of it aimed by the graspability index) and a held-out
# one, train the CPU-small CNN, export the planner, then let it pick fresh trays it never saw (against
# two baselines) and plan on one of them.
demo: $(VENV)/.installed
	$(WARPICK) decompose $(DEMO_PARTS) --out $(DEMO)/decomposition.json --preview $(DEMO)/preview.png
	$(WARPICK) simulate --parts $(DEMO_PARTS) --piles 12 --trials-per-pile 16 --workers 2 \
		--random-share 0.2 --policy graspability --policy-share 0.25 --seed 1 --out $(DEMO)/train.mcap --overwrite
	$(WARPICK) simulate --parts $(DEMO_PARTS) --piles 4 --trials-per-pile 12 --workers 2 \
		--seed 2 --out $(DEMO)/test.mcap --overwrite
	$(WARPICK) inspect $(DEMO)/train-w*.mcap --png $(DEMO)/pile.png
	rm -rf $(DEMO)/train
	$(VENV)/bin/warpick-train fit --config configs/demo.yaml --data.paths '[$(DEMO)/train-w*.mcap]' \
		--data.test_paths '[$(DEMO)/test-w*.mcap]'
	$(WARPICK) export $(DEMO)/train/best.ckpt --out $(DEMO)/planner.pt
	$(WARPICK) export $(DEMO)/train/best.ckpt --out $(DEMO)/planner_dense.pt --rows 24 --cols 24
	$(WARPICK) evaluate --parts $(DEMO_PARTS) --part-count 30 --trays 2 --trays-per-run 1 --workers 2 --attempts 3 \
		--baselines top_most graspability --planner cnn=$(DEMO)/planner_dense.pt \
		--out $(DEMO)/closed_loop.json --png $(DEMO)/closed_loop.png --save-depth $(DEMO)/fresh_tray.npy
	$(WARPICK) plan $(DEMO)/planner.pt $(DEMO)/fresh_tray.npy --out $(DEMO)/plan.png
	@echo
	@echo "warpick demo: everything is in $(DEMO)/"
	@echo "  decomposition.json, preview.png  the parts and their boxes"
	@echo "  train-w*.mcap, test-w*.mcap      simulated trials (open them in Foxglove); pile.png one pile"
	@echo "  train/best.ckpt                   the trained CNN; train/csv/version_0/table_ii.png its held-out confusion matrix"
	@echo "  planner.pt, planner_dense.pt     TorchScript planners, 8x6x6 and 8x24x24 candidates (run without warpick)"
	@echo "  closed_loop.json, closed_loop.png  picking fresh trays: the CNN against the baselines"
	@echo "  fresh_tray.npy, plan.png         a tray it never saw, and its 288 scored candidates"

# The closed-loop benchmark's ranker, trained on stacked bins of all nine bundled parts (the four held-out
# parts stay unseen): one training round per seed in RANKER_SEEDS (40 bins x 20 trials, 80 % of them aimed by
# the graspability index, 20 % uniformly random; 9-10 min each on 2 cores) and one per seed in
# RANKER_PREPICK_SEEDS on bins being emptied (RANKER_PREPICK_PILES bins x 20 trials, each bin first picked
# 0-9 times by the index: --prepicks 9; about 13 min each at 40 bins: a pick that simulates every part costs
# more than a trial), then the CPU-small network in the grasp frame (configs/ranker.yaml, about 8 min),
# exported symmetry-averaged: about 61 min in all, measured round by round on 2 cores (README). A finished
# round is kept (its .done file):
# an interrupted run goes on from the rounds not finished; other seeds train again.
# Then: benchmarks/bench_closed_loop.py [--part-set heldout] --planner ranker=out/ranker/planner.pt --proposals 16
# RANKER (the folder) and RANKER_PARTS (the parts of its bins) may be set to train another ranker, e.g.
# make random-parts && make ranker RANKER=out/ranker-random RANKER_PARTS="data/parts/*.obj data/random/*.obj"
RANKER       ?= out/ranker
RANKER_SEEDS ?= 43 47 53
RANKER_PREPICK_SEEDS ?= 67 71
RANKER_PREPICK_PILES ?= 40
RANKER_PARTS ?= $(sort $(wildcard data/parts/*.obj))
# Where the finger tips aim below the surface at the grasp point in every round's trials [mm]; the planner records
# it, and the closed loop must run at the same depth (bench_closed_loop.py --grasp-depth-mm).
RANKER_GRASP_DEPTH_MM ?= 15
comma        := ,
empty        :=
space        := $(empty) $(empty)

ranker: $(RANKER)/planner.pt

# configs/ranker.yaml's training on the shards $(2) (globs), its checkpoint and logs in $(1)/train.
define ranker_fit
	rm -rf $(1)/train
	$(VENV)/bin/warpick-train fit --config configs/ranker.yaml --trainer.default_root_dir $(1)/train \
		--trainer.logger.init_args.save_dir $(1)/train --trainer.callbacks.init_args.dirpath $(1)/train \
		--data.paths '[$(subst $(space),$(comma),$(strip $(2)))]'
endef

$(RANKER)/round%.done: | $(VENV)/.installed
	$(WARPICK) simulate --parts $(RANKER_PARTS) --piles 40 --trials-per-pile 20 --workers 2 --worlds 20 \
		--random-share 0.2 --policy graspability --policy-share 0.8 --grasp-depth-mm $(RANKER_GRASP_DEPTH_MM) --seed $* \
		--out $(RANKER)/round$*.mcap --overwrite
	touch $@

$(RANKER)/prepick%.done: | $(VENV)/.installed
	$(WARPICK) simulate --parts $(RANKER_PARTS) --piles $(RANKER_PREPICK_PILES) --trials-per-pile 20 --workers 2 \
		--worlds 20 --random-share 0.2 --policy graspability --policy-share 0.8 --prepicks 9 \
		--grasp-depth-mm $(RANKER_GRASP_DEPTH_MM) --seed $* \
		--out $(RANKER)/prepick$*.mcap --overwrite
	touch $@

RANKER_SHARDS := $(foreach s,$(RANKER_SEEDS),$(RANKER)/round$(s)-w*.mcap) \
	$(foreach s,$(RANKER_PREPICK_SEEDS),$(RANKER)/prepick$(s)-w*.mcap)

$(RANKER)/train/last.ckpt: $(foreach s,$(RANKER_SEEDS),$(RANKER)/round$(s).done) \
		$(foreach s,$(RANKER_PREPICK_SEEDS),$(RANKER)/prepick$(s).done) configs/ranker.yaml
	$(call ranker_fit,$(RANKER),$(RANKER_SHARDS))

$(RANKER)/planner.pt: $(RANKER)/train/last.ckpt
	$(WARPICK) export $< --symmetries 4 --out $@

# Copy `make ranker`'s planner to data/planners/ranker.pt (committed: the benchmark's ranker without its training
# hours) with data/planners/ranker.json, the record of how it was made (tests/test_bundled_planner.py checks both).
bundle-ranker: $(RANKER)/planner.pt
	$(PY) data/planners/bundle.py $(RANKER) --recipe "make ranker RANKER_PARTS='$(RANKER_PARTS)' RANKER_SEEDS='$(RANKER_SEEDS)' RANKER_PREPICK_SEEDS='$(RANKER_PREPICK_SEEDS)' RANKER_PREPICK_PILES=$(RANKER_PREPICK_PILES) RANKER_GRASP_DEPTH_MM=$(RANKER_GRASP_DEPTH_MM)"

# On-policy rounds for the ranker: bins being emptied by the ranker of `make ranker` itself (--prepicks 9 with it
# as --prepick-policy), 80 % of each bin's 20 trials aimed by it (its 16 best distinct of the index's 16
# proposals, the descent check on: the candidates it would pick), then the same training on `make ranker`'s
# shards and these (about 23-25 min a round, 15 min training on 2 cores). RANKER_ONPOLICY (the folder) and
# RANKER_ONPOLICY_SEEDS may be set; a finished round is kept (its .done file).
RANKER_ONPOLICY       ?= out/ranker-onpolicy
RANKER_ONPOLICY_SEEDS ?= 79 83
# The checks the ranker's trials are aimed with (simulate's --policy-descent-check, --policy-grip-check): the
# closed loop's policy they stand for, e.g. RANKER_ONPOLICY_CHECKS="--policy-descent-check --policy-grip-check".
RANKER_ONPOLICY_CHECKS ?= --policy-descent-check

ranker-onpolicy: $(RANKER_ONPOLICY)/planner.pt

$(RANKER_ONPOLICY)/prepick%.done: $(RANKER)/planner.pt | $(VENV)/.installed
	$(WARPICK) simulate --parts $(RANKER_PARTS) --piles 40 --trials-per-pile 20 --workers 2 --worlds 20 \
		--random-share 0.2 --policy $(RANKER)/planner.pt --policy-proposals 16 $(RANKER_ONPOLICY_CHECKS) \
		--policy-share 0.8 --prepicks 9 --prepick-policy $(RANKER)/planner.pt --grasp-depth-mm $(RANKER_GRASP_DEPTH_MM) --seed $* \
		--out $(RANKER_ONPOLICY)/prepick$*.mcap --overwrite
	touch $@

RANKER_ONPOLICY_SHARDS := $(RANKER_SHARDS) $(foreach s,$(RANKER_ONPOLICY_SEEDS),$(RANKER_ONPOLICY)/prepick$(s)-w*.mcap)

$(RANKER_ONPOLICY)/train/last.ckpt: $(foreach s,$(RANKER_ONPOLICY_SEEDS),$(RANKER_ONPOLICY)/prepick$(s).done) \
		$(RANKER)/train/last.ckpt configs/ranker.yaml
	$(call ranker_fit,$(RANKER_ONPOLICY),$(RANKER_ONPOLICY_SHARDS))

$(RANKER_ONPOLICY)/planner.pt: $(RANKER_ONPOLICY)/train/last.ckpt
	$(WARPICK) export $< --symmetries 4 --out $@

# The ranker trained again for checked proposals (evaluate --checked-proposals): on-policy rounds of the checked index,
# whose bins it empties itself (--prepicks 9 with it as --prepick-policy) and 80 % of whose 20 trials a bin are its
# first choices one after the other (graspability+dc+gw: the candidates a planner with checked proposals re-ranks),
# then the same training on `make ranker`'s shards and these. RANKER_CHECKED (the folder) and RANKER_CHECKED_SEEDS
# may be set; a finished round is kept (its .done file).
RANKER_CHECKED       ?= out/ranker-checked
RANKER_CHECKED_SEEDS ?= 89

ranker-checked: $(RANKER_CHECKED)/planner.pt

$(RANKER_CHECKED)/prepick%.done: | $(VENV)/.installed
	$(WARPICK) simulate --parts $(RANKER_PARTS) --piles 40 --trials-per-pile 20 --workers 2 --worlds 20 \
		--random-share 0.2 --policy graspability+dc+gw --policy-share 0.8 --prepicks 9 \
		--prepick-policy graspability+dc+gw --grasp-depth-mm $(RANKER_GRASP_DEPTH_MM) --seed $* \
		--out $(RANKER_CHECKED)/prepick$*.mcap --overwrite
	touch $@

$(RANKER_CHECKED)/train/last.ckpt: $(foreach s,$(RANKER_CHECKED_SEEDS),$(RANKER_CHECKED)/prepick$(s).done) \
		$(foreach s,$(RANKER_SEEDS),$(RANKER)/round$(s).done) \
		$(foreach s,$(RANKER_PREPICK_SEEDS),$(RANKER)/prepick$(s).done) configs/ranker.yaml
	$(call ranker_fit,$(RANKER_CHECKED),$(RANKER_SHARDS) $(foreach s,$(RANKER_CHECKED_SEEDS),$(RANKER_CHECKED)/prepick$(s)-w*.mcap))

$(RANKER_CHECKED)/planner.pt: $(RANKER_CHECKED)/train/last.ckpt
	$(WARPICK) export $< --symmetries 4 --out $@

# The experiments of docs/results.md (about three hours on 2 cores from scratch); reuses data and models in out/experiments.
results: $(VENV)/.installed
	$(WARPICK) experiment all --out out/experiments --report docs/results.md

test: $(VENV)/.installed
	$(PY) -m pytest -q

# Regenerate the bundled parts from data/parts/make_parts.py.
parts: $(VENV)/.installed
	$(PY) data/parts/make_parts.py

# Random training parts (data/random, not in git): RANDOM_COUNT parts of make_parts.py's random family.
RANDOM_COUNT ?= 40
RANDOM_SEED  ?= 0
random-parts: $(VENV)/.installed
	$(PY) data/parts/make_parts.py --set random --count $(RANDOM_COUNT) --seed $(RANDOM_SEED)

clean:
	rm -rf out .cache .pytest_cache
