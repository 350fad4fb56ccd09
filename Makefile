# amv-codegen: model file -> derive/ -> generated/ -> src/amv_codegen/ -> run directory.
# Every target sets up .venv itself (python3 -m venv + pip install -e .[dev]).

PYTHON3 ?= python3
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
MODEL   ?= src/amv_codegen/models/pelican_2dof.toml
MODELS  ?= $(wildcard src/amv_codegen/models/*.toml)
OUT     ?= generated
PYTEST_ARGS ?=

.PHONY: venv derive firmware check-generated test sim stability tune bench clean help

help:
	@echo "make sim              run the paper's scenario on the bundled benchmark (amv-sim)"
	@echo "make stability        stability report of the bundled benchmark (amv-stability)"
	@echo "make tune             tune its gains (amv-tune)"
	@echo "make test             run the test suite"
	@echo "make derive           regenerate generated/<model>/ from MODEL=$(MODEL) (OUT=$(OUT))"
	@echo "make firmware         derive, incl. generated/<model>/firmware/ (embeddable C99, float/double)"
	@echo "make check-generated  fail with a diff if generated/ is stale (every bundled model, MODELS=...)"
	@echo "make bench            run the benchmarks, write BENCHMARKS.md"
	@echo "make docs             regenerate docs/model-file.md from the specification code"

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON3) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

derive: $(STAMP)
	$(PY) -m derive $(MODEL) --out $(OUT)

# derive writes generated/<model>/firmware/ too; this target also checks that it
# builds warning-free as C99 (float and double) with the host compiler.
firmware: derive
	$(PY) -m derive.firmware_check $(OUT)/$$($(PY) -c "from derive.urdf import load_source as l; print(l('$(MODEL)')[0].name)")/firmware

check-generated: $(STAMP)
	for m in $(MODELS); do $(PY) -m derive.check $$m --against $(OUT) || exit 1; done

test: $(STAMP)
	bash scripts/install-system-tools.sh
	$(PY) -m pytest $(PYTEST_ARGS)

sim: $(STAMP)
	$(PY) -m amv_codegen.sim

stability: $(STAMP)
	$(PY) -m amv_codegen.cli.stability

tune: $(STAMP)
	$(PY) -m amv_codegen.cli.tune

bench: $(STAMP)
	$(PY) -m bench

docs: $(STAMP)
	$(PY) -c "from amv_codegen.spec.reference import markdown; open('docs/model-file.md', 'w').write(markdown())"

clean:
	rm -rf build runs .pytest_cache
