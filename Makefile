# Two commands do everything on a fresh machine:  `make demo`  and  `make test`.
VENV  := .venv
PY    := $(VENV)/bin/python
STAMP := $(VENV)/.iglnav-installed
BROWSER := $(VENV)/.iglnav-browser
JOBS  ?= 2

.PHONY: setup demo test test-slow test-all clean

$(STAMP): setup.cfg pyproject.toml scripts/setup.sh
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

clean:
	rm -rf $(VENV) runs .pytest_cache
