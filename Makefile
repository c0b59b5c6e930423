# Two commands do all set-up from a fresh clone: `make demo` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: test demo bench lint clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

# The library's own tests run the reference, even beside a student's active exercise workspace.
test: $(STAMP)
	DCOURSE_EXERCISES=off $(PY) -m pytest -q

demo: $(STAMP)
	$(PY) -m diffusion_course.cli demo

bench: $(STAMP)
	-$(PY) -m pip install --quiet -e '.[dev,compare]'
	$(PY) scripts/benchmark.py all

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) runs .pytest_cache
