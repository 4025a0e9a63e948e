# `make figures` sets up .venv and regenerates every result and figure; `make test` runs the tests.
#
# A graph over the studies' outputs: a study is its folder's settings.json (written last), a plot
# script's figures a stamp in figures/. `make figures` runs only what is missing or older than
# what it is made from (its script, the library, the folders it reads), and `make -j2 figures`
# runs independent studies at once, with the same bytes. A remade study starts afresh
# (--fresh=True); one that was interrupted resumes. The long studies' settings are presets/*.txt.
PYTHON := .venv/bin/python

.PHONY: figures data systems adaptive asymptotics building building-year suite instances compute docs test test-fast benchmark clean

.venv/installed: requirements.txt
	python3 -m venv .venv
	$(PYTHON) -m pip install --quiet -r requirements.txt
	touch $@

# What every study is made from: the modules the scripts import (docs/architecture.md), and the install.
LIBRARY := ltv_system.py mpc.py nn_prediction.py experiment.py plotting.py \
	$(wildcard harness/*.py dynamics/*.py solvers/*.py predictions/*.py controllers/*.py metrics/*.py systems/*.py) \
	.venv/installed
# A study whose settings.json exists but is older than what it is made from is remade from nothing.
FRESH = $(if $(wildcard $@),--fresh=True)
# A plot's stamp: written when its figures are.
STAMP = @mkdir -p figures && touch $@

# --- the studies of `make figures` --------------------------------------------------------------

data/offline/settings.json: run_ltv_ground_truth_parameters.py $(LIBRARY)
	$(PYTHON) $< --out_dir=$(@D) $(FRESH)
data/param_noise/settings.json: run_ltv_with_param_noise.py $(LIBRARY)
	$(PYTHON) $< --out_dir=$(@D) $(FRESH)
data/regret_curve/settings.json: run_ltv_dynamic_regret_curve_analysis.py $(LIBRARY)
	$(PYTHON) $< --out_dir=$(@D) $(FRESH)
data/regret_curve_zero/settings.json: run_ltv_dynamic_regret_curve_analysis.py $(LIBRARY)
	$(PYTHON) $< --terminal_cost=zero --out_dir=$(@D) $(FRESH)
data/regret_curve_dare/settings.json: run_ltv_dynamic_regret_curve_analysis.py $(LIBRARY)
	$(PYTHON) $< --terminal_cost=dare --out_dir=$(@D) $(FRESH)
data/nn_prediction/settings.json: run_ltv_with_nn_predictions.py $(LIBRARY)
	$(PYTHON) $< --out_dir=$(@D) $(FRESH)
data/regret_vs_u_max/settings.json: run_regret_vs_system.py $(LIBRARY)
	$(PYTHON) $< --out_dir=$(@D) $(FRESH)
data/regret_vs_gamma/settings.json: run_regret_vs_system.py $(LIBRARY)
	$(PYTHON) $< --swept=GAMMA --values=0,0.25,0.5,1,2 --out_dir=$(@D) $(FRESH)
data/best_horizon/settings.json: run_best_horizon.py $(LIBRARY)
	$(PYTHON) $< --out_dir=$(@D) $(FRESH)
# The GAPS/BAPS benchmark's controllers by name (the script's default, every one that runs there, adds adaptive-hedge).
BENCHMARK_CONTROLLERS := fixed,best-fixed,baps,gaps,gaps-final,self-tuning-lambda,oracle-statistics,plugin-horizon,least-squares,hedge
data/adaptive_horizon/settings.json: run_adaptive_horizon.py $(LIBRARY)
	$(PYTHON) $< --controllers=$(BENCHMARK_CONTROLLERS) --out_dir=$(@D) $(FRESH)
data/adaptive_horizon_1e6/settings.json: run_adaptive_horizon.py $(LIBRARY)
	$(PYTHON) $< --controllers=$(BENCHMARK_CONTROLLERS) --episode_length=1000000 --out_dir=$(@D) $(FRESH)

# The theory's constants read the grid and the curves, and the systems' curves once `make systems` made them.
SYSTEM_CURVES := data/regret_curve_constrained data/regret_curve_nonlinear data/regret_curve_pendulum
CURVES := data/regret_curve data/regret_curve_zero data/regret_curve_dare
data/perturbation/settings.json: run_perturbation_analysis.py $(LIBRARY) data/param_noise/settings.json \
		$(CURVES:%=%/settings.json) $(wildcard $(SYSTEM_CURVES:%=%/settings.json))
	$(PYTHON) $< --out_dir=$(@D)

STUDIES := offline param_noise regret_curve regret_curve_zero regret_curve_dare nn_prediction perturbation \
	regret_vs_u_max regret_vs_gamma best_horizon adaptive_horizon adaptive_horizon_1e6
data: $(STUDIES:%=data/%/settings.json)

# --- the figures --------------------------------------------------------------------------------

# The folders a plot reads if they are there (made by the longer targets below).
SYSTEM_GRIDS := data/param_noise_constrained data/param_noise_nonlinear data/param_noise_pendulum
PAPER_ADAPTIVE := data/adaptive_horizon_ltv data/adaptive_horizon_ltv_regime data/adaptive_horizon_ltv_growing \
	data/adaptive_horizon_ltv_decaying data/adaptive_horizon_ltv_cumulative data/adaptive_horizon_ltv_published \
	data/adaptive_horizon_ltv_published_cumulative data/adaptive_horizon_network
optional = $(wildcard $(1:%=%/settings.json))

figures/.plot_dynamic_regret: plot_dynamic_regret.py $(LIBRARY) data/param_noise/settings.json \
		data/regret_curve/settings.json data/nn_prediction/settings.json data/regret_vs_u_max/settings.json \
		data/regret_vs_gamma/settings.json $(call optional,$(SYSTEM_GRIDS) $(SYSTEM_CURVES))
	$(PYTHON) $<
	$(STAMP)
figures/.plot_per_step_error: plot_per_step_error.py $(LIBRARY) data/param_noise/settings.json \
		$(call optional,$(SYSTEM_GRIDS))
	$(PYTHON) $<
	$(STAMP)
figures/.plot_perturbation_analysis: plot_perturbation_analysis.py $(LIBRARY) data/perturbation/settings.json
	$(PYTHON) $<
	$(STAMP)
figures/.plot_best_horizon: plot_best_horizon.py $(LIBRARY) data/best_horizon/settings.json
	$(PYTHON) $<
	$(STAMP)
figures/.plot_adaptive_horizon: plot_adaptive_horizon.py $(LIBRARY) data/adaptive_horizon/settings.json \
		data/adaptive_horizon_1e6/settings.json $(call optional,$(PAPER_ADAPTIVE))
	$(PYTHON) $<
	$(STAMP)

PLOTS := dynamic_regret per_step_error perturbation_analysis best_horizon adaptive_horizon
figures: data $(PLOTS:%=figures/.plot_%)

# --- the constrained, nonlinear and pendulum studies --------------------------------------------

# Their grid and curve studies with the batched interior-point backend (solvers/qp_batched.py; the DPP
# and IPOPT backends give the same inputs to 1e-6 and 1e-5, in far longer: docs/speed.md), each sweep
# on one Dask worker per core (WORKERS = 0: see harness/parallel.py); then the theory's constants and
# the figures again, with them.
data/param_noise_%/settings.json: run_ltv_with_param_noise.py $(LIBRARY)
	$(PYTHON) $< --system=$(subst constrained,ltv-constrained,$*) --backend=batched --out_dir=$(@D) $(FRESH)
data/regret_curve_%/settings.json: run_ltv_dynamic_regret_curve_analysis.py $(LIBRARY)
	$(PYTHON) $< --system=$(subst constrained,ltv-constrained,$*) --backend=batched --out_dir=$(@D) $(FRESH)

systems: $(SYSTEM_GRIDS:%=%/settings.json) $(SYSTEM_CURVES:%=%/settings.json)
	$(MAKE) figures

# --- the adaptive-horizon studies of the paper's system (presets/paper_*.txt, network_adaptive.txt) --

data/adaptive_horizon_ltv/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/paper_adaptive.txt
	$(PYTHON) $< --preset=paper_adaptive --noise_model=iid --out_dir=$(@D) $(FRESH)
data/adaptive_horizon_ltv_regime/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/paper_adaptive.txt
	$(PYTHON) $< --preset=paper_adaptive --noise_model=regime --out_dir=$(@D) $(FRESH)
data/adaptive_horizon_ltv_growing/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/paper_adaptive.txt
	$(PYTHON) $< --preset=paper_adaptive --noise_model=growing:0.5 --out_dir=$(@D) $(FRESH)
data/adaptive_horizon_ltv_decaying/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/paper_adaptive.txt
	$(PYTHON) $< --preset=paper_adaptive --noise_model=decaying:0.5 --out_dir=$(@D) $(FRESH)
data/adaptive_horizon_ltv_cumulative/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/paper_cumulative.txt \
		presets/paper_adaptive.txt
	$(PYTHON) $< --preset=paper_cumulative --out_dir=$(@D) $(FRESH)
data/adaptive_horizon_ltv_published/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/paper_published.txt
	$(PYTHON) $< --preset=paper_published --noise_model=iid --out_dir=$(@D) $(FRESH)
data/adaptive_horizon_ltv_published_cumulative/settings.json: run_adaptive_horizon.py $(LIBRARY) \
		presets/paper_published.txt
	$(PYTHON) $< --preset=paper_published --noise_model=cumulative --out_dir=$(@D) $(FRESH)
data/adaptive_horizon_network/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/network_adaptive.txt \
		data/nn_prediction/settings.json
	$(PYTHON) $< --preset=network_adaptive --out_dir=$(@D) $(FRESH)

adaptive: $(PAPER_ADAPTIVE:%=%/settings.json)
	$(MAKE) figures

# --- the building on real weather (not part of `figures`) ---------------------------------------

# A week of each season (the day of the year it starts) through the grid script with every weather
# forecaster, the forecasts of the same week as predictions files with the forecasters' own errors,
# every online controller of a time-varying system on the same forecasts, and their figures. The grid study of a
# week fits its forecasts and keeps them in its folder (forecasts/, checked with its results); the week's other two
# studies read them there (--forecasts_from, read-only, each file checked against that folder's checksums), so each
# week is fitted once.
BUILDING_DAYS := winter:14 spring:105 summer:196 autumn:288
start_day = $(word 2,$(subst :, ,$(filter $(1):%,$(BUILDING_DAYS))))
BUILDING_HORIZONS := 1,2,3,4,6,8,12,16,24,36,48
data/building_%/settings.json: run_ltv_with_param_noise.py $(LIBRARY)
	$(PYTHON) $< --system=building --predictions=weather --start_day=$(call start_day,$*) --seeds=200 \
		--horizons=$(BUILDING_HORIZONS) --out_dir=$(@D) $(FRESH)
data/forecasts_%/settings.json: run_export_predictions.py $(LIBRARY) data/building_%/settings.json
	$(PYTHON) $< --start_day=$(call start_day,$*) --lookahead=48 --forecasts_from=data/building_$* --out_dir=$(@D)
data/online_building_%/settings.json: run_adaptive_horizon.py $(LIBRARY) data/building_%/settings.json
	$(PYTHON) $< --system=building --predictions=weather --terminal_cost=myopic --start_day=$(call start_day,$*) \
		--controllers=fixed,best-fixed,averaged,corrected,baps,gaps,gaps-final,self-tuning-lambda,hedge \
		--horizons=$(BUILDING_HORIZONS) --episode_length=168 --forecasts_from=data/building_$* --out_dir=$(@D) $(FRESH)
SEASONS := winter spring summer autumn
figures/.plot_building: plot_building.py $(LIBRARY) $(SEASONS:%=data/building_%/settings.json) \
		$(SEASONS:%=data/forecasts_%/settings.json) $(SEASONS:%=data/online_building_%/settings.json)
	$(PYTHON) $<
	$(STAMP)
building: figures/.plot_building

# Every online controller on the year (8,400 hours from day 14, every forecaster, a Dask worker per core: WORKERS = 0),
# its costs week by week, then the figures and figures/building_year.csv: the year's costs relative to MPC with
# perfect forecasts, the spread of the same ratio over the year's 50 weeks.
data/online_building_year/settings.json: run_adaptive_horizon.py $(LIBRARY)
	$(PYTHON) $< --system=building --predictions=weather --terminal_cost=myopic --start_day=14 \
		--controllers=fixed,best-fixed,averaged,corrected,baps,gaps,gaps-final,self-tuning-lambda,hedge,adaptive-hedge \
		--horizons=$(BUILDING_HORIZONS) --episode_length=8400 --cost_period=168 --out_dir=$(@D) $(FRESH)
building-year: data/online_building_year/settings.json figures/.plot_building
	$(PYTHON) plot_building.py

# --- the suite of instances for hedge (not part of `figures`) ----------------------------------

# Every online controller and the rules over them (hedge, adaptive-hedge) on the instances of
# presets/suite_*.txt: the GAPS/BAPS benchmark at T = 10^4 and 10^6, the paper's system with every
# error model (disturbance and full errors), the network's predictions, the building's four season
# weeks, the instances of published papers (docs/instances.md), and two long episodes that change
# regime; plot_suite.py's figure and table of them (metrics/suite.py).
suite_model = $(if $(filter growing decaying,$(1)),$(1):0.5,$(1))
data/suite_paper_%/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/suite_paper.txt
	$(PYTHON) $< --preset=suite_paper --noise_model=$(call suite_model,$*) --out_dir=$(@D) $(FRESH)
data/suite_paper_full_%/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/suite_paper.txt \
		presets/suite_paper_full.txt
	$(PYTHON) $< --preset=suite_paper_full --noise_model=$(call suite_model,$*) --out_dir=$(@D) $(FRESH)
data/suite_building_%/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/suite_building.txt
	$(PYTHON) $< --preset=suite_building --start_day=$(call start_day,$*) --out_dir=$(@D) $(FRESH)
data/suite_%/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/suite_%.txt
	$(PYTHON) $< --preset=suite_$* --out_dir=$(@D) $(FRESH)
data/suite_benchmark_1e6/settings.json: presets/suite_benchmark.txt
data/suite_paper5/settings.json: presets/suite_paper.txt
data/suite_paper5_full/settings.json: presets/suite_paper_full.txt presets/suite_paper.txt
data/suite_network/settings.json: presets/network_adaptive.txt data/nn_prediction/settings.json
$(foreach name,robot_tracking ev_charging lac slow_target,$(eval data/suite_$(name)/settings.json: presets/paper_$(name).txt))
data/suite_lac_long/settings.json: presets/suite_lac.txt presets/paper_lac.txt
data/suite_regime_long/settings.json: presets/suite_paper.txt
SUITE := benchmark benchmark_1e6 paper_iid paper_cumulative paper_regime paper_growing paper_decaying \
	paper_full_iid paper_full_regime paper_full_growing paper_full_decaying paper5 paper5_full network \
	$(SEASONS:%=building_%) robot_tracking ev_charging lac slow_target lac_long regime_long
figures/.plot_suite: plot_suite.py $(LIBRARY) $(SUITE:%=data/suite_%/settings.json)
	$(PYTHON) $<
	$(STAMP)
suite: figures/.plot_suite

# --- random instances that judge hedge (not part of `figures`) ---------------------------------

# hedge, adaptive-hedge and every online candidate on the 200 random instances of the claim seeds 1000..1199
# (run_instances.py's default; its DEV seeds 0..49: --instances=0..49), a worker per core: the distribution of their
# cost over the best single online candidate (summary.csv) and every instance above 1.05 x with its cause (above.csv).
data/instances/settings.json: run_instances.py run_adaptive_horizon.py $(LIBRARY)
	$(PYTHON) $< --out_dir=$(@D) $(FRESH)
instances: data/instances/settings.json

# --- compute as a cost (not part of `figures`) -------------------------------------------------

# Regret and seconds per step of every fixed horizon and backend (run_compute_front.py): the paper's system
# (riccati, dpp, cvxpy), the bounded one (batched, dpp) and the building's winter week on its forecasts, and
# their figure; hedge with a compute price over the paper system's fixed horizons, priced by their DPP seconds
# (presets/compute_hedge.txt), at every price of COMPUTE_PRICES. The timings are this machine's: the studies run one after the other (order-only
# prerequisites) so that `make -j2 compute` does not time one beside another.
COMPUTE_FRONTS := data/compute_front data/compute_front_constrained data/compute_front_building
data/compute_front/settings.json: run_compute_front.py $(LIBRARY)
	$(PYTHON) $< --out_dir=$(@D) $(FRESH)
data/compute_front_constrained/settings.json: run_compute_front.py $(LIBRARY) | data/compute_front/settings.json
	$(PYTHON) $< --system=ltv-constrained --out_dir=$(@D) $(FRESH)
data/compute_front_building/settings.json: run_compute_front.py $(LIBRARY) | data/compute_front_constrained/settings.json
	$(PYTHON) $< --system=building --predictions=weather --seeds=200 --horizons=$(BUILDING_HORIZONS) \
		--out_dir=$(@D) $(FRESH)
COMPUTE_PRICES := 0.01 0.1 1 10
data/compute_hedge_%/settings.json: run_adaptive_horizon.py $(LIBRARY) presets/compute_hedge.txt presets/suite_paper.txt \
		data/compute_front/settings.json
	$(PYTHON) $< --preset=compute_hedge --compute_price=$* --out_dir=$(@D) $(FRESH)
figures/.plot_compute_front: plot_compute_front.py $(LIBRARY) $(COMPUTE_FRONTS:%=%/settings.json) \
		$(COMPUTE_PRICES:%=data/compute_hedge_%/settings.json)
	$(PYTHON) $<
	$(PYTHON) $< --seconds=cpu_seconds_per_step
	$(STAMP)
compute: figures/.plot_compute_front

# --- long episodes (not part of `figures`) ------------------------------------------------------

# The assumption check, the curves to T = 10,000 of the published and bounded variants
# (presets/asymptotics_curve.txt) and errors that shrink (presets/decaying_curve.txt), and their figure.
data/assumptions/settings.json: run_assumption_check.py $(LIBRARY)
	$(PYTHON) $< --out_dir=$(@D)
data/asymptotics_%/settings.json: run_ltv_dynamic_regret_curve_analysis.py $(LIBRARY) presets/asymptotics_curve.txt
	$(PYTHON) $< --preset=asymptotics_curve --variant=$* --out_dir=$(@D) $(FRESH)
data/asymptotics_decaying_%/settings.json: run_ltv_dynamic_regret_curve_analysis.py $(LIBRARY) \
		presets/decaying_curve.txt
	$(PYTHON) $< --preset=decaying_curve --noise_model=decaying:$* --out_dir=$(@D) $(FRESH)

ASYMPTOTICS := assumptions asymptotics_published asymptotics_bounded asymptotics_decaying_0.25 \
	asymptotics_decaying_0.5 asymptotics_decaying_0.75
figures/.plot_asymptotics: plot_asymptotics.py $(LIBRARY) $(ASYMPTOTICS:%=data/%/settings.json)
	$(PYTHON) $<
	$(STAMP)
asymptotics: figures/.plot_asymptotics

# The README's figures (docs/figures/) redrawn from the current code, and the tables of docs/
# checked against the data (make_docs.py exits 1 naming a table that differs).
docs: adaptive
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
