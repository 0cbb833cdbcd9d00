# packoff_monitor: set-up, demo and tests. `make demo` and `make test` create .venv at the
# repo root when it is absent and install the pinned set (requirements.txt + constraints.txt).

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)
export MPLBACKEND := Agg

.PHONY: demo test test-fast lint bench bags constraints clean

$(STAMP): requirements.txt constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt -c constraints.txt
	$(PY) -c "import site, pathlib; pathlib.Path(site.getsitepackages()[0], 'packoff_monitor_dev.pth').write_text('$(CURDIR)\n')"
	touch $(STAMP)

DEMO := demo_out

# The main job: calibrate on the bundled flow sweep, review the bundled pack-off bag.
demo: $(STAMP)
	rm -rf $(DEMO) && mkdir -p $(DEMO)
	$(PY) -m packoff_monitor calibrate bags/calibration_sweep --well bags/paper_well.yaml \
	    --out $(DEMO)/calibration.yaml
	$(PY) -m packoff_monitor review bags/paper_packoff --well bags/paper_well.yaml \
	    --calibration $(DEMO)/calibration.yaml --out $(DEMO)
	cat $(DEMO)/paper_packoff/events.jsonl

# The whole suite on every core (pytest-xdist; each node test claims its own ROS_DOMAIN_ID).
test: $(STAMP)
	$(PY) -m pytest -q -n auto --dist worksteal test

# Everything that needs no DDS, no colcon and no other process, less the few tests marked
# slow (minutes each; a faster test in this lane holds each one's property, named in its
# marker's comment), on every core (pytest-xdist). `make test` runs them all.
test-fast: $(STAMP)
	$(PY) -m pytest -q -n auto --dist worksteal -m "not dds and not subprocess and not colcon and not slow" test

lint: $(STAMP)
	$(PY) -m pytest -q test/test_flake8.py test/test_pep257.py

# The 24 h soak (bench/bench_soak.py, ~50 min) is run by hand; see README "Benchmarks".
bench: $(STAMP)
	for b in $(filter-out bench/bench_soak.py,$(wildcard bench/bench_*.py)); do \
	    echo "== $$b"; $(PY) $$b || exit 1; done

bags: $(STAMP)
	$(PY) -m packoff_monitor simulate bags/calibration_sweep.scenario.yaml --out bags/calibration_sweep --force
	$(PY) -m packoff_monitor simulate bags/paper_packoff.scenario.yaml --out bags/paper_packoff --force

constraints: $(STAMP)
	$(PY) -m pip freeze --all --exclude-editable | grep -v -E '^(packoff|pip==)' > constraints.txt

clean:
	rm -rf $(VENV) build install log demo_out
