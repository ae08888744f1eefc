# datagen: `make demo` and `make test` each work on a fresh clone (both depend on setup).
PY := .venv/bin/python
STAMP := .venv/.setup-stamp
MANIFEST ?= manifests/train.toml
OUT ?= out/shards
JOBS ?= 2

.PHONY: setup demo test test-latest lock bench shards dqs audit ablations clean

setup: $(STAMP)

# re-run setup only when what it builds from changes
$(STAMP): pyproject.toml requirements.lock scripts/setup.sh scripts/setup-cgal.sh CMakeLists.txt \
          $(wildcard cgal_wrap/CMakeLists.txt cgal_wrap/*.cpp cgal_wrap/*.hpp) \
          $(wildcard stream_copy/CMakeLists.txt stream_copy/*.cpp stream_copy/*.hpp) \
          $(wildcard pair_kernels/CMakeLists.txt pair_kernels/*.cpp pair_kernels/*.hpp)
	bash scripts/setup.sh
	touch $@

demo: setup
	$(PY) -m datagen.demo

test: setup
	$(PY) -m pytest -q

# the tests on the newest versions pyproject.toml allows, in .venv-latest (the lock untouched)
test-latest:
	bash scripts/setup.sh --latest
	DATAGEN_TEST_LATEST=1 .venv-latest/bin/python -m pytest -q

# regenerate requirements.lock from pyproject.toml (uv pip compile, see scripts/lock.sh)
lock: setup
	bash scripts/lock.sh

bench: setup
	$(PY) bench/run_all.py

clean:
	rm -rf build out .pytest_cache .venv-latest

shards: setup
	$(PY) -m datagen.cli build $(MANIFEST) --out $(OUT) --jobs $(JOBS)

dqs: setup
	$(PY) -m datagen.cli build manifests/dqs_finetune.toml --out $(or $(DQS_OUT),out/dqs_finetune) --jobs $(JOBS)

# the paper's ablation table, one build per manifests/ablations/*.toml (embedded default)
ablations: setup
	for m in manifests/ablations/*.toml; do \
	  $(PY) -m datagen.cli plan $$m && \
	  $(PY) -m datagen.cli build $$m --out out/ablations/$$(basename $$m .toml) --jobs $(JOBS) || exit 1; \
	done

audit: setup
	$(PY) -m datagen.cli audit $(or $(SHARDS),out/demo/shards) --out $(or $(AUDIT_OUT),out/demo/audit)
