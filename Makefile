# amv-codegen: model file -> derive/ -> generated/ -> src/amv_codegen/ -> run directory.
# Every target sets up .venv itself (python3 -m venv + pip install -e), with only what it needs:
#   the runtime (pip install -e .)           make sim, stability, docs
#   + derive    (pip install -e '.[derive]') make derive, firmware, check-generated, tune
#                                            (tune derives the --parametric-inertia model it checks)
#   + dev       (pip install -e '.[dev]')    make test, bench (dev includes derive)
# One .venv, one stamp per level; a larger install also stamps the levels it includes.

PYTHON3 ?= python3
VENV    := .venv
PY      := $(VENV)/bin/python
RUNTIME := $(VENV)/.installed-runtime
DERIVE  := $(VENV)/.installed-derive
DEV     := $(VENV)/.installed-dev
MODEL   ?= src/amv_codegen/models/pelican_2dof.toml
MODELS  ?= $(wildcard src/amv_codegen/models/*.toml)
OUT     ?= generated
PYTEST_ARGS ?=

.PHONY: venv derive firmware check-generated test sim stability tune bench docs clean help

help:
	@echo "make sim              run the paper's scenario on the bundled benchmark (amv-sim)"
	@echo "make stability        stability report of the bundled benchmark (amv-stability)"
	@echo "make tune             tune its gains (amv-tune)"
	@echo "make test             run the test suite"
	@echo "make derive           regenerate generated/<model>/ from MODEL=$(MODEL) (OUT=$(OUT))"
	@echo "make firmware         derive, incl. generated/<model>/firmware/ (embeddable C99, float/double)"
	@echo "make check-generated  fail with a diff if generated/ is stale (every bundled model, MODELS=...)"
	@echo "make bench            run the benchmarks, write BENCHMARKS.md"
	@echo "make docs             regenerate docs/model-file.md and README's log table from the code"

venv: $(DEV)

# $(call install,EXTRAS,STAMP FILES): the editable install with EXTRAS ("" or "[derive]" ...), then the stamps
define install
	test -x $(PY) || $(PYTHON3) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.$(1)'
	touch $(2)
endef

$(RUNTIME): pyproject.toml
	$(call install,,$(RUNTIME))

$(DERIVE): pyproject.toml
	$(call install,[derive],$(DERIVE) $(RUNTIME))

$(DEV): pyproject.toml
	$(call install,[dev],$(DEV) $(DERIVE) $(RUNTIME))

derive: $(DERIVE)
	$(PY) -m derive $(MODEL) --out $(OUT)

# derive writes generated/<model>/firmware/ too; this target also checks that it
# builds warning-free as C99 (float and double) with the host compiler.
firmware: derive
	$(PY) -m derive.firmware_check $(OUT)/$$($(PY) -c "from derive.urdf import load_source as l; print(l('$(MODEL)')[0].name)")/firmware

check-generated: $(DERIVE)
	for m in $(MODELS); do $(PY) -m derive.check $$m --against $(OUT) || exit 1; done

test: $(DEV)
	bash scripts/install-system-tools.sh
	$(PY) -m pytest $(PYTEST_ARGS)

sim: $(RUNTIME)
	$(PY) -m amv_codegen.sim

stability: $(RUNTIME)
	$(PY) -m amv_codegen.cli.stability

tune: $(DERIVE)
	$(PY) -m amv_codegen.cli.tune

bench: $(DEV)
	$(PY) -m bench

docs: $(RUNTIME)
	$(PY) -c "from amv_codegen.spec.reference import markdown; open('docs/model-file.md', 'w').write(markdown())"
	$(PY) -c "from amv_codegen.sim.reports import readme_with_log_table as r; t = open('README.md').read(); open('README.md', 'w').write(r(t))"

clean:
	rm -rf build runs .pytest_cache
