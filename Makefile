# One command each: `make eval` (set up + run the main job), `make test` (set up + test suite).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: eval eval-hard test setup preview clean report

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test,rl,ray,fast]'
	touch $(STAMP)

setup: $(STAMP)

# ends by comparing the run against the shipped reference scorecard (evaluation/references/default.json), row by
# row within the seed-to-seed tolerance: whether this machine reproduces the README's table
eval: $(STAMP)
	$(PY) run_eval.py --out results/default --workers 2
	-$(PY) -m evaluation.reference results/default

# the hard suite (7 scenarios x 6 pose sources x 3 seeds, about 20 minutes on 2 cores), compared the
# same way against evaluation/references/hard.json
eval-hard: $(STAMP)
	$(PY) run_eval.py --suite hard --out results/hard --workers 2
	-$(PY) -m evaluation.reference results/hard

preview: $(STAMP)
	$(PY) -m clgo_env.preview --out results/preview.png

test: $(STAMP)
	$(PY) -m pytest

clean:
	rm -rf $(VENV) results

# Every figure quoted in the README, regenerated (about 60 minutes on 2 cores).
report: $(STAMP)
	$(PY) -m perception.clgo.plot_log --chain runs/s1/log.csv runs/s1_h100/log.csv runs/s1_c3/log.csv runs/s2/log.csv runs/s2_c3/log.csv runs/s2_endD/log.csv --out docs/clgo_learning_curve.png || true
	$(PY) -m perception.precision_audit
	for s in balanced rare visual hills curves; do \
	  $(PY) -m perception.benchmark --detector clgo --split $$s --frames 200 --pose gt,fixed,predicted \
	    --json results/bench_clgo_$$s.json || exit 1; done
	$(PY) -m perception.benchmark --detector ipm-classic --detector-arg pose_estimator=clgo --split balanced \
	  --frames 200 --pose gt,fixed,predicted --json results/bench_ipm_classic_balanced.json
	$(PY) run_eval.py --out results/default --workers 2
	$(PY) run_eval.py --suite hard --workers 2 --out results/hard
	$(PY) run_eval.py --suite hard --detector oracle-2d --pose gt fixed --check-headroom --workers 2 --out results/headroom
	$(PY) run_eval.py --suite hard --sweep calibration-pitch --detector oracle-2d --pose gt fixed --workers 2 \
	  --out results/sweep_calibration_pitch
	$(PY) -m evaluation.centre_error --json results/centre_error.json
	$(PY) run_eval.py --detector ipm-classic --detector-arg pose_estimator=clgo --pose gt fixed tracked \
	  --out results/ipm_classic --workers 2
	$(PY) run_eval.py --sweep bump-height --pose gt predicted tracked --out results/sweep_bump --workers 2
	$(PY) benchmarks/render.py
	$(PY) benchmarks/env_steps.py
	$(PY) benchmarks/clgo_speed.py
	$(PY) benchmarks/speed_summary.py
	$(PY) -m perception.clgo.complexity
