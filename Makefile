# The liquid toolchain's pipeline. `make demo` runs the main job on a small embedded default,
# `make test` runs the tests. Every stage is a target whose prerequisites are its input files.

CARGO      ?= cargo
TARGET_DIR ?= $(or $(CARGO_TARGET_DIR),target)
BIN        := $(TARGET_DIR)/release
OUT        ?= demo-out
TOOLS      := sph-sim sdf-from-particles optical-flow-defo defo-train pc-patch pc-upsample eval-metrics

.PHONY: all build test demo bench bench-io clean help

all: build

help:
	@echo "make build      release build of the seven tools ($(BIN)/)"
	@echo "make test       the test suite (needs python3 + numpy; uses pvpython if present)"
	@echo "make demo       the main job on a small embedded default (outputs in $(OUT)/)"
	@echo "make bench-io   I/O throughput against numpy (writes to BENCHMARKS.md by hand)"

build:
	$(CARGO) build --release --bins

test:
	@python3 -c "import numpy" 2>/dev/null || { echo "make test: python3 with numpy is required (pip install numpy)"; exit 1; }
	LIQUID_REQUIRE_NUMPY=1 $(CARGO) test --release

# The demo grows with each tool. In this version only the foundation (file formats, grids,
# command-line conventions) exists; the seven tools are stubs that say so when run.
demo: build
	@echo "make demo: this version has the foundation only (file formats, grids, CLI conventions)."
	@echo "make demo: none of the seven tools is built yet, so there is no pipeline to run; each stub says so:"
	@for t in $(TOOLS); do $(BIN)/$$t --quiet 2>&1 | sed 's/^/  /'; done; true

bench: bench-io

bench-io:
	$(CARGO) bench --bench io

clean:
	rm -rf $(OUT)
