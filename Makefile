# `make figures` sets up .venv and regenerates every result and figure; `make test` runs the tests.
PYTHON := .venv/bin/python

.PHONY: figures data systems adaptive asymptotics docs test test-fast benchmark clean

.venv/installed: requirements.txt
	python3 -m venv .venv
	$(PYTHON) -m pip install --quiet -r requirements.txt
	touch $@

data: .venv/installed
	$(PYTHON) run_ltv_ground_truth_parameters.py
	$(PYTHON) run_ltv_with_param_noise.py
	$(PYTHON) run_ltv_dynamic_regret_curve_analysis.py
	$(PYTHON) run_ltv_dynamic_regret_curve_analysis.py --terminal_cost=zero --out_dir=data/regret_curve_zero
	$(PYTHON) run_ltv_dynamic_regret_curve_analysis.py --terminal_cost=dare --out_dir=data/regret_curve_dare
	$(PYTHON) run_ltv_with_nn_predictions.py
	$(PYTHON) run_perturbation_analysis.py
	$(PYTHON) run_regret_vs_system.py
	$(PYTHON) run_regret_vs_system.py --swept=GAMMA --values=0,0.25,0.5,1,2 --out_dir=data/regret_vs_gamma
	$(PYTHON) run_best_horizon.py
	$(PYTHON) run_adaptive_horizon.py
	$(PYTHON) run_adaptive_horizon.py --episode_length=1000000 --out_dir=data/adaptive_horizon_1e6

figures: data
	$(PYTHON) plot_dynamic_regret.py
	$(PYTHON) plot_per_step_error.py
	$(PYTHON) plot_perturbation_analysis.py
	$(PYTHON) plot_best_horizon.py
	$(PYTHON) plot_adaptive_horizon.py

# The grid and curve studies of the constrained, nonlinear and pendulum systems, and their figures
# beside the LTV ones, with the batched interior-point backend (qp_batched; the DPP and IPOPT backends
# give the same inputs to 1e-6 and 1e-5, and took 106 minutes for these six studies here). Each sweep
# runs its chunks on one Dask worker per core (WORKERS = 0: see harness/parallel.py).
systems: data
	$(PYTHON) run_ltv_with_param_noise.py --system=ltv-constrained --backend=batched --out_dir=data/param_noise_constrained
	$(PYTHON) run_ltv_dynamic_regret_curve_analysis.py --system=ltv-constrained --backend=batched --out_dir=data/regret_curve_constrained
	$(PYTHON) run_ltv_with_param_noise.py --system=nonlinear --backend=batched --out_dir=data/param_noise_nonlinear
	$(PYTHON) run_ltv_dynamic_regret_curve_analysis.py --system=nonlinear --backend=batched --out_dir=data/regret_curve_nonlinear
	$(PYTHON) run_ltv_with_param_noise.py --system=pendulum --backend=batched --out_dir=data/param_noise_pendulum
	$(PYTHON) run_ltv_dynamic_regret_curve_analysis.py --system=pendulum --backend=batched --out_dir=data/regret_curve_pendulum
	$(PYTHON) run_perturbation_analysis.py
	$(PYTHON) plot_dynamic_regret.py
	$(PYTHON) plot_perturbation_analysis.py

# Long episodes: the assumption check, the curves to T = 10,000 of the published and bounded variants
# (k = 0.1 T, 0.5 T, T; disturbance errors, eps = 0.1; six noise seeds) and their figure. Not part of
# `figures`: the two curves took 14 and 13 minutes of wall time here (two cores shared with other work).
ASYMPTOTICS_CURVE := --horizon_ratios=0.1,0.5,1.0 --episode_lengths=200,400,800,1600,3200,6400,10000 \
	--noise_seeds=200,201,202,203,204,205 --noise_types=disturbance --noise_strengths=0.1

# Errors that shrink, eps (1 + t)^-beta, on the bounded variant with k = T (20 s each here).
DECAYING_CURVE := --horizon_ratios=1.0 --episode_lengths=200,400,800,1600,3200 --noise_seeds=200,201,202,203,204 \
	--noise_types=disturbance --noise_strengths=0.1

# The adaptive-horizon study on the paper's system: every horizon 1..100, 25 noise strengths, 20 seeds,
# both noise settings, with the paper's iid errors and with a change of regime (4 minutes each here).
PAPER_ADAPTIVE := --system=ltv --terminal_cost=myopic --noise_types=disturbance,full \
	--controllers=fixed,best-fixed,averaged,corrected --horizons=$(shell seq -s, 1 100) --episode_length=100 \
	--noise_strengths=0.001,0.00133,0.00178,0.00237,0.00316,0.00422,0.00562,0.0075,0.01,0.0133,0.0178,0.0237,0.0316,0.0422,0.0562,0.075,0.1,0.133,0.178,0.237,0.316,0.422,0.562,0.75,1.0 \
	--seeds=$(shell seq -s, 200 219) --system_seed=100

# The same with the errors of the GAPS/BAPS code, which accumulate along the window (disturbance errors only).
comma := ,
PAPER_CUMULATIVE := $(subst --noise_types=disturbance$(comma)full,--noise_types=disturbance,$(PAPER_ADAPTIVE))

# The published methods on the paper's system (their window form, adaptive_varying) beside the fixed horizons and our
# rules: 5 episodes per seed, each controller keeping what it learned, disturbance errors (iid and cumulative).
PAPER_PUBLISHED := --system=ltv --terminal_cost=myopic --noise_types=disturbance \
	--controllers=fixed,best-fixed,averaged,corrected,baps,gaps,gaps-final,self-tuning-lambda \
	--horizons=$(shell seq -s, 1 100) --episode_length=100 --episodes=5 --noise_strengths=0.001,0.01,0.1,0.316,1.0 \
	--seeds=$(shell seq -s, 200 219) --system_seed=100

# The same with the predictions of the network of data/nn_prediction (made by `data`), one episode per checkpoint.
NETWORK_ADAPTIVE := --predictions=network --network_dir=data/nn_prediction --system=ltv --terminal_cost=myopic \
	--controllers=fixed,best-fixed,bootstrap-horizon --horizons=$(shell seq -s, 1 100) --episode_length=100 \
	--system_seed=100

adaptive: data
	$(PYTHON) run_adaptive_horizon.py $(PAPER_ADAPTIVE) --noise_model=iid --out_dir=data/adaptive_horizon_ltv
	$(PYTHON) run_adaptive_horizon.py $(PAPER_ADAPTIVE) --noise_model=regime --out_dir=data/adaptive_horizon_ltv_regime
	$(PYTHON) run_adaptive_horizon.py $(PAPER_ADAPTIVE) --noise_model=growing:0.5 --out_dir=data/adaptive_horizon_ltv_growing
	$(PYTHON) run_adaptive_horizon.py $(PAPER_ADAPTIVE) --noise_model=decaying:0.5 --out_dir=data/adaptive_horizon_ltv_decaying
	$(PYTHON) run_adaptive_horizon.py $(PAPER_CUMULATIVE) --noise_model=cumulative --out_dir=data/adaptive_horizon_ltv_cumulative
	$(PYTHON) run_adaptive_horizon.py $(PAPER_PUBLISHED) --noise_model=iid --out_dir=data/adaptive_horizon_ltv_published
	$(PYTHON) run_adaptive_horizon.py $(PAPER_PUBLISHED) --noise_model=cumulative \
		--out_dir=data/adaptive_horizon_ltv_published_cumulative
	$(PYTHON) run_adaptive_horizon.py $(NETWORK_ADAPTIVE) --out_dir=data/adaptive_horizon_network
	$(PYTHON) plot_adaptive_horizon.py

asymptotics: .venv/installed
	$(PYTHON) run_assumption_check.py
	$(PYTHON) run_ltv_dynamic_regret_curve_analysis.py --variant=published $(ASYMPTOTICS_CURVE) --out_dir=data/asymptotics_published
	$(PYTHON) run_ltv_dynamic_regret_curve_analysis.py --variant=bounded $(ASYMPTOTICS_CURVE) --out_dir=data/asymptotics_bounded
	for beta in 0.25 0.5 0.75; do $(PYTHON) run_ltv_dynamic_regret_curve_analysis.py --variant=bounded \
		--noise_model=decaying:$$beta $(DECAYING_CURVE) --out_dir=data/asymptotics_decaying_$$beta || exit 1; done
	$(PYTHON) plot_asymptotics.py

# The README's figures (docs/figures/) redrawn from the current code, and the tables of docs/
# checked against the data (make_docs.py exits 1 naming a table that differs).
docs: figures adaptive
	$(PYTHON) make_docs.py

test: .venv/installed
	$(PYTHON) -m pytest

# The unit tests and known answers, without the tests that run whole scripts (tests/conftest.py).
test-fast: .venv/installed
	$(PYTHON) -m pytest -m "not script"

benchmark: .venv/installed
	$(PYTHON) benchmark.py

clean:
	rm -rf data figures
