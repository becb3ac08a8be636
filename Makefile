# mfeplan: one venv, one model, one pipeline.
PY      ?= python3.11
VENV    ?= .venv
BIN     := $(VENV)/bin
# YAPSS, the side-by-side of benchmarks/bench_yapss.py (and tests/test_yapss.py): it pins casadi <= 3.7.2,
# and runs on the project's 3.8.2, so it is installed without its dependencies (theirs are ours, and mpmath)
YAPSS   := yapss==0.2.3
DB_URL  := https://raw.githubusercontent.com/nasa/GTM_DesignSim/9717143270144aca1f5d38d7c24c0fce678d1589/gtm_design/config/T2_polynomial_aerodatabase.mat

.PHONY: setup test bench database estimator promote-estimators figures plan montecarlo clean

setup: $(VENV)/.installed
	@if [ -z "$$GTM_AERO_DB" ]; then $(BIN)/python -m models.gtm.fetch --url $(DB_URL) --out data/T2_polynomial_aerodatabase.mat; \
	else $(BIN)/python -m models.gtm.fetch --check "$$GTM_AERO_DB"; fi

$(VENV)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,train]'
	$(BIN)/python -m pip install -q --no-deps '$(YAPSS)'
	touch $@

test: setup
	$(BIN)/python -m pytest -q

bench:
	$(BIN)/python -m pytest -q -m slow
	$(BIN)/python benchmarks/bench_trim.py
	$(BIN)/python benchmarks/bench_estimator.py
	$(BIN)/python benchmarks/bench_planner.py
	$(BIN)/python benchmarks/bench_realtime.py
	$(BIN)/python benchmarks/bench_parametric_envelope.py
	$(BIN)/python benchmarks/bench_prebuilt.py
	$(BIN)/python benchmarks/bench_yapss.py
	$(BIN)/python benchmarks/bench_pivoting.py

database: data/mfe.h5 data/mfe-aileron.h5 data/mfe-aileron-left.h5 data/mfe-aileron-left-midpoints.h5 data/mfe-f16.h5 data/mfe-damage.h5 data/mfe-elevator.h5 data/mfe-elevator-midpoints.h5 data/mfe-elevator-quarters.h5 data/mfe-rudder-upper.h5 data/mfe-rudder-lower.h5 data/mfe-elevator-left.h5 data/mfe-elevator-left-midpoints.h5

data/mfe.h5: configs/database.toml
	$(BIN)/python -m pipelines.database --config configs/database.toml --out $@ --resume

data/mfe-%.h5: configs/database-%.toml
	$(BIN)/python -m pipelines.database --config $< --out $@ --resume

# trained and evaluated into data/estimators/; nothing shipped changes until `make promote-estimators`
estimator: data/mfe.h5 data/mfe-aileron.h5 data/mfe-aileron-left.h5 data/mfe-aileron-left-midpoints.h5 data/mfe-f16.h5 data/mfe-damage.h5 data/mfe-elevator.h5 data/mfe-elevator-midpoints.h5 data/mfe-elevator-quarters.h5 data/mfe-rudder-upper.h5 data/mfe-rudder-lower.h5 data/mfe-elevator-left.h5 data/mfe-elevator-left-midpoints.h5
	$(BIN)/python -m envelope.train --mfe-db data/mfe.h5 --out data/estimators/plain
	$(BIN)/python -m envelope.train --mfe-db data/mfe.h5 --envelope reserved --out data/estimators/reserved
	$(BIN)/python -m envelope.evaluate --mfe-db data/mfe.h5 --estimator data/estimators/plain --figure out/figures
	$(BIN)/python -m envelope.evaluate --mfe-db data/mfe.h5 --estimator data/estimators/reserved
	$(BIN)/python -m envelope.slices --mfe-db data/mfe-aileron.h5 --envelope reserved --hold-out 2.5,7.5,12.5,17.5 --out data/estimators/aileron-reserved
	$(BIN)/python -m envelope.evaluate --mfe-db data/mfe-aileron.h5 --estimator data/estimators/aileron-reserved
	$(BIN)/python -m envelope.train --mfe-db data/mfe-aileron.h5 --envelope reserved --hold-out 2.5,7.5,12.5,17.5 --out data/estimators/aileron-network
	$(BIN)/python -m envelope.evaluate --mfe-db data/mfe-aileron.h5 --estimator data/estimators/aileron-network
	$(BIN)/python -m envelope.train --mfe-db data/mfe-f16.h5 --hold-out 7.5,12.5 --out data/estimators/f16-plain
	$(BIN)/python -m envelope.evaluate --mfe-db data/mfe-f16.h5 --estimator data/estimators/f16-plain
	$(BIN)/python -m envelope.slices --mfe-db data/mfe-damage.h5 --envelope reserved --out data/estimators/damage-reserved
	$(BIN)/python -m envelope.slices --mfe-db data/mfe-aileron-left.h5 --envelope reserved --held-out-db data/mfe-aileron-left-midpoints.h5 --out data/estimators/aileron-left-reserved
	$(BIN)/python -m envelope.evaluate --mfe-db data/mfe-aileron-left-midpoints.h5 --estimator data/estimators/aileron-left-reserved
	$(BIN)/python -m envelope.slices --mfe-db data/mfe-elevator.h5 data/mfe-elevator-midpoints.h5 --envelope reserved --held-out-db data/mfe-elevator-quarters.h5 --out data/estimators/elevator-reserved
	$(BIN)/python -m envelope.evaluate --mfe-db data/mfe-elevator-quarters.h5 --estimator data/estimators/elevator-reserved
	$(BIN)/python -m envelope.slices --mfe-db data/mfe-rudder-upper.h5 --envelope reserved --hold-out 3.75,8.75,13.75,18.75 --out data/estimators/rudder-upper-reserved
	$(BIN)/python -m envelope.slices --mfe-db data/mfe-rudder-lower.h5 --envelope reserved --hold-out 3.75,8.75,13.75,18.75 --out data/estimators/rudder-lower-reserved
	$(BIN)/python -m envelope.slices --mfe-db data/mfe-elevator-left.h5 --envelope reserved --held-out-db data/mfe-elevator-left-midpoints.h5 --out data/estimators/elevator-left-reserved
	$(BIN)/python -m envelope.evaluate --mfe-db data/mfe-elevator-left-midpoints.h5 --estimator data/estimators/elevator-left-reserved

# the explicit step: each trained estimator checked and swapped in as the shipped one of its name
promote-estimators:
	for e in plain reserved aileron-reserved aileron-left-reserved f16-plain damage-reserved elevator-reserved rudder-upper-reserved rudder-lower-reserved elevator-left-reserved; do $(BIN)/python -m envelope.promote data/estimators/$$e --as $$e || exit 1; done

plan: setup
	$(BIN)/python -m pipelines.emergency --scenario scenarios/paper.toml --out out/paper

montecarlo: setup
	$(BIN)/python -m pipelines.montecarlo --config configs/montecarlo.toml --out out/montecarlo

figures: data/mfe.h5
	$(BIN)/python -m pipelines.figures envelope --mfe-db data/mfe.h5 --out out/figures

clean:
	rm -rf $(VENV) build *.egg-info
