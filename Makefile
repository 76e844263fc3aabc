# Two commands do everything on a fresh machine:  `make demo`  and  `make test`.
VENV  := .venv
PY    := $(VENV)/bin/python
STAMP := $(VENV)/.iglnav-installed
BROWSER := $(VENV)/.iglnav-browser
JOBS  ?= 2

.PHONY: setup demo test test-slow test-all lint notebooks clean

$(STAMP): setup.cfg pyproject.toml constraints.txt scripts/setup.sh
	bash scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

# test-only: Debian's Chromium, so the HTML report is checked in a real browser (never fatal: those tests skip)
$(BROWSER): scripts/setup_browser.sh | $(STAMP)
	bash scripts/setup_browser.sh
	touch $(BROWSER)

demo: $(STAMP)
	$(VENV)/bin/iglnav demo

# `make test`: everything but the few real-data refinement and training runs marked slow (minutes each under load);
# `make test-slow` runs those; CI (.ci/run) runs both.
test: $(STAMP) $(BROWSER)
	$(PY) -m pytest -n $(JOBS) -q -m "not slow"

test-slow: $(STAMP) $(BROWSER)
	$(PY) -m pytest -n $(JOBS) -q -m slow

test-all: test test-slow

# flake8 with the selection in setup.cfg [flake8]; CI runs it before the tests
lint: $(STAMP)
	$(PY) -m flake8 iglnav_geo networks pipelines tests scripts

# both notebooks executed, figures inline, into runs/notebooks/ (open them: `.venv/bin/jupyter lab runs/notebooks/`):
# on their built-in examples, or on your runs: LOC_RESULTS=R.json[,...] (eval-localization), NAV_RESULTS=
# results.json[,...] (navigate)
NB_OUT := runs/notebooks
NBCONVERT = $(VENV)/bin/jupyter nbconvert --to notebook --execute --ExecutePreprocessor.timeout=3600 --output-dir $(NB_OUT)
notebooks: $(STAMP)
	mkdir -p $(NB_OUT)
	IGLNAV_RESULTS="$(LOC_RESULTS)" IGLNAV_NB_WORK=$(abspath $(NB_OUT))/localization_example \
	  $(NBCONVERT) notebooks/localization_error.ipynb
	IGLNAV_RESULTS="$(NAV_RESULTS)" IGLNAV_NB_WORK=$(abspath $(NB_OUT))/episodes_example \
	  $(NBCONVERT) notebooks/episodes.ipynb
	@echo "executed: $(NB_OUT)/localization_error.ipynb $(NB_OUT)/episodes.ipynb; open: $(VENV)/bin/jupyter lab $(NB_OUT)"

clean:
	rm -rf $(VENV) runs .pytest_cache
