# Two commands do everything on a fresh machine:  `make demo`  and  `make test`.
VENV  := .venv
PY    := $(VENV)/bin/python
STAMP := $(VENV)/.iglnav-installed
JOBS  ?= 2

.PHONY: setup demo test test-fast clean

$(STAMP): setup.cfg pyproject.toml scripts/setup.sh
	bash scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/iglnav demo

test: $(STAMP)
	$(PY) -m pytest -n $(JOBS) -q

test-fast: $(STAMP)
	$(PY) -m pytest -n $(JOBS) -q -m "not slow"

clean:
	rm -rf $(VENV) runs .pytest_cache
