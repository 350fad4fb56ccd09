# amv-codegen: model file -> derive/ -> generated/ -> src/amv_codegen/ -> run directory.
# Every target sets up .venv itself (python3 -m venv + pip install -e), with only what it needs:
#   the runtime (pip install -e .)           make sim, stability
#   + derive    (pip install -e '.[derive]') make derive, firmware, check-generated, tune
#                                            (tune derives the --parametric-inertia model it checks)
#   + dev       (pip install -e '.[dev]')    make test, bench, examples, docs (dev includes derive, sweep, docs)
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

.PHONY: venv derive firmware check-generated test sim stability tune bench bench-envs docs examples clean help

help:
	@echo "make sim              run the paper's scenario on the bundled benchmark (amv-sim)"
	@echo "make pil              20 s of the paper's scenario with the firmware on the emulated Cortex-M4F (amv-pil, QEMU)"
	@echo "make stability        stability report of the bundled benchmark (amv-stability)"
	@echo "make tune             tune its gains (amv-tune)"
	@echo "make test             run the test suite"
	@echo "make derive           regenerate generated/<model>/ from MODEL=$(MODEL) (OUT=$(OUT))"
	@echo "make firmware         derive, incl. generated/<model>/firmware/ (embeddable C99, float/double)"
	@echo "make check-generated  fail with a diff if generated/ is stale (every bundled model, MODELS=...)"
	@echo "make bench            run the benchmarks, write BENCHMARKS.md"
	@echo "make bench-envs       the reach environment's steps/s alone (RotorPy beside), bench/results/envs.md"
	@echo "make examples         run every tutorial's script in examples/ (figures into docs/figures/, EXAMPLES_OUT=...)"
	@echo "make docs             regenerate the generated pages, run the examples, build the site into site/ (mkdocs --strict)"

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

.PHONY: pil
pil: $(RUNTIME)
	bash scripts/install-system-tools.sh
	$(PY) -m amv_codegen.pil --duration 20

stability: $(RUNTIME)
	$(PY) -m amv_codegen.cli.stability

tune: $(DERIVE)
	$(PY) -m amv_codegen.cli.tune

bench: $(DEV)
	$(PY) -m bench

# the reach environment's throughput alone (bench/results/envs.md; `make bench` includes it)
bench-envs: $(DEV)
	$(PY) -m bench.envs

# The examples' figures are what the tutorials show: docs/figures/<example>/ (gitignored), or EXAMPLES_OUT.
EXAMPLES_OUT ?= docs/figures
# every tutorial's script; not the benchmarks among them (train_ppo.py needs the rl-train extra and trains
# for minutes: docs/rl.md gives its command)
BENCH_EXAMPLES := examples/train_ppo.py
examples: $(DEV)
	for f in $(filter-out $(BENCH_EXAMPLES),$(wildcard examples/[a-z]*.py)); do MPLBACKEND=Agg $(PY) $$f --out $(EXAMPLES_OUT)/$$(basename $$f .py) || exit 1; done

docs: $(DEV)
	$(PY) -c "from amv_codegen.spec.reference import markdown; open('docs/model-file.md', 'w').write(markdown())"
	$(PY) -c "from amv_codegen.sim.reports import readme_with_log_table as r; t = open('docs/simulation.md').read(); open('docs/simulation.md', 'w').write(r(t))"
	$(MAKE) examples EXAMPLES_OUT=docs/figures
	$(PY) -m mkdocs build --strict --site-dir site

clean:
	rm -rf build runs .pytest_cache site docs/figures
