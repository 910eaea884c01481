# The liquid toolchain's pipeline. `make demo` runs the main job on a small embedded default,
# `make test` runs the tests. Every stage is a target whose prerequisites are its input files.

SHELL      := /bin/bash
CARGO      ?= cargo
TARGET_DIR ?= $(or $(CARGO_TARGET_DIR),target)
BIN        := $(TARGET_DIR)/release
OUT        ?= demo-out
TOOLS      := sph-sim sdf-from-particles optical-flow-defo defo-train pc-patch pc-upsample eval-metrics

.PHONY: all build install lint check-pysph previews video video-4d test fuzz demo demo-data seams-3d bench bench-io bench-emd bench-sph bench-sph-vs-splishsplash bench-million bench-serve bench-sdf explore clean help paper-a paper-a-2d paper-a-4d paper-a-stairs paper-b paper-b-2d paper-b-3d fig7 table2

all: build

help:
	@echo "make build      release build of the seven tools ($(BIN)/)"
	@echo "make install    the seven tools into PREFIX/bin (default ~/.local/bin; PREFIX=/usr/local for all users), the shipped models into PREFIX/share/liquid-dl/models"
	@echo "make lint       cargo fmt --check and cargo clippy -D warnings (CI runs it)"
	@echo "make previews   PNGs of every demo stage rendered by ParaView, and a ParaView state file (after make demo: 15 s)"
	@echo "make video      MP4s (ParaView + ffmpeg) of the demo's dam break (low-res | upsampled | high-res), patch hand-overs switched vs seamless + steady, and the models without | with temporal loss (after make demo: about 2.5 minutes, table2's runs included)"
	@echo "make video-4d   MP4 of paper A's 4D drop model (make paper-a-4d) generating two new alpha as surfaces over time"
	@echo "make test       the test suite, one real make demo included (needs python3 + numpy; uses pvpython and xvfb-run if present)"
	@echo "make fuzz       every reader on mutated inputs from testdata/fuzz/ (FUZZ_ITERATIONS=10000 per file, a fresh FUZZ_SEED; about 4 minutes)"
	@echo "make demo       the main job on a small embedded default (outputs in $(OUT)/)"
	@echo "make demo-data  the demo's files only (no tables printed; make -q demo-data: up to date?)"
	@echo "make paper-a-2d paper A's fig. 4 ablation on a 20 x 20 drop-2d sweep (about 2 minutes alone, 3.5 beside a build; PA_ADVECTION=fused trains paper A's models in the fused form)"
	@echo "make paper-a-4d the same on a 3 x 3 x 3 drop-3d sweep as 40^4 space-time SDFs (about 35 minutes)"
	@echo "make paper-a-stairs the same on a 5 x 5 x 5 stairs-3d sweep (wall, two steps) as 50^4-node space-time SDFs (about 90 minutes)"
	@echo "make paper-b-2d paper B's Table 1 in 2D: a dam break at 200 fps, r = 9, both variants (about 25 minutes)"
	@echo "make paper-b-3d paper B's Table 1 in 3D at the paper's settings: five training runs (three dam-break aspects, a drop, a fall down two steps) and a held-out one at 400 fps, 6,000 pairs, r = 8, k_max 1280 (about 55 minutes)"
	@echo "make seams-3d   issue 41: paper-b-3d's model with and without temporal loss, switched and seamless + steady, on a procedural surface and a low-res dam break: Table 2 and the jitter table (about 80 minutes with its training)"
	@echo "make explore    paper A's interactive page on the shipped 4D drop model (drop-4d, make paper-a-4d's), at http://127.0.0.1:8470/"
	@echo "make bench-serve the page's benchmark in headless Chromium (click to presented picture, a 5 s slider drag with real mouse events: pictures per second, lag; playback)"
	@echo "make fig7       paper B's fig. 7: latent-space temporal frequency with and without temporal loss (15 s after make demo)"
	@echo "make table2     paper B's Table 2: the demo's 3D models with and without temporal loss on a procedural moving surface (about 2 minutes, the demo's models included)"
	@echo "make bench-io   I/O throughput against numpy"
	@echo "make bench-emd  eval-metrics points on 10k clouds that differ a lot, beside POT's exact EMD (about 2 minutes)"
	@echo "make bench-sdf  sdf-from-particles --sparse beside splashsurf (SPLASHSURF=path), about 8 minutes"
	@echo "make bench-sph  sph-sim alone on SPlisHSPlasH's dam-break scene (two sizes, about 2 minutes)"
	@echo "make bench-sph-vs-splishsplash  sph-sim beside SPlisHSPlasH IISPH/DFSPH, built from SPLISHSPLASH_SRC and SPLISHSPLASH_DEPS (builds once ~18 min, runs ~12 min)"
	@echo "make bench-million pc-upsample run on 512,000 particles per frame, Table 3's scale, full coverage seamless + steady and switched, surface-only, decomposition read (about 8 minutes)"

build:
	$(CARGO) build --release --bins

# The seven tools onto the PATH: `make install` puts them in ~/.local/bin, PREFIX=/usr/local for all users.
PREFIX     ?= $(HOME)/.local
install: build
	install -d $(DESTDIR)$(PREFIX)/bin
	install -m 755 $(addprefix $(BIN)/,$(TOOLS)) $(DESTDIR)$(PREFIX)/bin/
	@echo "installed $(TOOLS) into $(DESTDIR)$(PREFIX)/bin"
	for m in models/*/; do install -d $(DESTDIR)$(PREFIX)/share/liquid-dl/$$m && install -m 644 $$m* $(DESTDIR)$(PREFIX)/share/liquid-dl/$$m; done
	@echo "installed the shipped models ($(notdir $(wildcard models/*))) into $(DESTDIR)$(PREFIX)/share/liquid-dl/models"
	@case ":$$PATH:" in *":$(PREFIX)/bin:"*) ;; *) \
	  echo "make install: $(PREFIX)/bin is not on your PATH; add it (e.g. to ~/.bashrc):"; \
	  echo "  export PATH=\"$(PREFIX)/bin:\$$PATH\""; \
	  echo "  (or install where PATH already looks: make install PREFIX=/usr/local)";; esac

# PNG previews of every stage of the demo, rendered by ParaView from the shipped manifest, and a
# ParaView state file (previews/demo.pvsm) that opens the main 3D outputs side by side
previews: demo-data
	@command -v pvpython >/dev/null || { echo "make previews: needs ParaView's pvpython (Debian: apt-get install paraview python3-paraview xvfb)"; exit 1; }
	$(if $(DISPLAY),,xvfb-run -a) pvpython scripts/previews.py testdata/previews.json $(OUT) $(OUT)/previews
	@echo "make previews: $(OUT)/previews/*.png; open $(OUT)/previews/demo.pvsm in ParaView (File > Load State)"

# the PySPH conversion test: installs pysph (builds from source, several minutes) and runs it
check-pysph:
	python3 -c "import pysph" 2>/dev/null || python3 -m pip install pysph
	$(CARGO) test --release --test integration a_pysph_run -- --nocapture

lint:
	$(CARGO) fmt --check
	$(CARGO) clippy --release --all-targets -- -D warnings

test:
	@python3 -c "import numpy" 2>/dev/null || { echo "make test: python3 with numpy is required (pip install numpy)"; exit 1; }
	LIQUID_REQUIRE_NUMPY=1 $(CARGO) test --release
	@python3 -c "import pysph" 2>/dev/null || echo "make test: skipped the PySPH conversion run (a_pysph_run...: pysph is not installed; make check-pysph installs it and runs it)"
	@log=$$(mktemp); if scripts/readme_shell.sh $(BIN) > $$log 2>&1; then tail -n 1 $$log; rm -f $$log; \
	  else tail -n 30 $$log; echo "make test: README.md's shell block failed (scripts/readme_shell.sh; log above)"; rm -f $$log; exit 1; fi

# The long fuzz run: make test runs 40 mutations of each file of testdata/fuzz/ with seed 1; this
# runs FUZZ_ITERATIONS with a new seed each time (a failure prints the seed and keeps the input).
FUZZ_ITERATIONS ?= 10000
FUZZ_SEED       ?= $(shell date +%s)
fuzz:
	LIQUID_FUZZ_ITERATIONS=$(FUZZ_ITERATIONS) LIQUID_FUZZ_SEED=$(FUZZ_SEED) \
	  $(CARGO) test --release --test integration mutated_inputs_give_errors -- --nocapture

# Data stages depend on their input files; the tools are order-only prerequisites (built when
# missing, but a rebuilt tool does not redo the data: `make clean` or delete a stage to redo it).
# The demo runs paper A's chain end to end and paper B's from the two simulations to Table 1 and
# an upsampled sequence.
SRC        := $(shell find src -name '*.rs') Cargo.toml
DEMO_SWEEP := testdata/demo_drop2d_sweep.json
DEMO_RUNS  := $(foreach i,$(shell seq -f %05g 0 15),$(OUT)/drop2d/run_$(i)/frames.pvd)

# paper A's data: one run per sweep entry (make -j2 runs two at a time)
$(OUT)/drop2d/run_%/frames.pvd: $(DEMO_SWEEP) | $(BIN)/sph-sim
	$(BIN)/sph-sim sweep $(DEMO_SWEEP) --index $$((10#$*)) -o $(OUT)/drop2d --vtk --quiet

# paper B's data: low- and high-resolution runs of one 3D scene
$(OUT)/dam3d-low/frames.pvd: | $(BIN)/sph-sim
	$(BIN)/sph-sim --scene dam-break-3d --spacing 0.01143 --duration 0.2 --fps 50 -o $(@D) --vtk --quiet
$(OUT)/dam3d-high/frames.pvd: | $(BIN)/sph-sim
	$(BIN)/sph-sim --scene dam-break-3d --spacing 0.005715 --duration 0.2 --fps 200 -o $(@D) --vtk --quiet

# cargo leaves a tool it did not need to relink with its old time: touch it, or make would call
# cargo again on every run (and `make -q demo-data` would never say "up to date")
$(addprefix $(BIN)/,$(TOOLS)): $(SRC)
	$(CARGO) build --release --bins
	@touch $@

# paper A: the SDF of frame 10 of every sweep run (2D), and one space-time grid of a 3D run
$(OUT)/sdf2d/sdf.stamp: $(DEMO_RUNS) | $(BIN)/sdf-from-particles
	$(BIN)/sdf-from-particles $(OUT)/drop2d --frames 10:11 --res 64 -o $(OUT)/sdf2d --vtk --quiet
	touch $@
$(OUT)/dam3d-low-4d.npz: $(OUT)/dam3d-low/frames.pvd | $(BIN)/sdf-from-particles
	$(BIN)/sdf-from-particles $(OUT)/dam3d-low --stack --res 32 -o $@ --vtk --quiet

# paper A: end-point deformations along the parameter cube's edges (psi0 = the run at alpha =
# (0, 0), c_1 = (1, 0), c_2 = (1, 1), picked by alpha), aligned, applied with beta = (1, 1); then
# both networks on the 4 x 4 sweep, fig. 4's ablation on its held-out fifth, and a new SDF
$(OUT)/defos2d/deformations.json: $(OUT)/sdf2d/sdf.stamp | $(BIN)/optical-flow-defo
	$(BIN)/optical-flow-defo endpoints --corners-from $(OUT)/sdf2d --res 33 -o $(@D) --vtk --quiet
$(OUT)/aligned2d/deformations.json: $(OUT)/defos2d/deformations.json
	$(BIN)/optical-flow-defo align $(OUT)/defos2d -o $(@D) --vtk --quiet
$(OUT)/defo2d-beta11.npz: $(OUT)/aligned2d/deformations.json
	$(BIN)/optical-flow-defo apply $(OUT)/sdf2d/run_00000/sdf_00010.npz --aligned $(OUT)/aligned2d --beta 1,1 -o $@ --vtk --quiet
$(OUT)/model2d/model.json: $(OUT)/aligned2d/deformations.json | $(BIN)/defo-train
	$(BIN)/defo-train fit $(OUT)/sdf2d --psi0 $(OUT)/sdf2d/run_00000/sdf_00010.npz --aligned $(OUT)/aligned2d \
	  -o $(@D) --steps-param 800 --steps-defo 400 --val-fraction 0.2 --quiet
$(OUT)/eval2d.txt: $(OUT)/model2d/model.json
	$(BIN)/defo-train eval --model $(OUT)/model2d $(OUT)/sdf2d > $@
$(OUT)/gen2d.npz: $(OUT)/model2d/model.json
	$(BIN)/defo-train generate --model $(OUT)/model2d --alpha 0.5,0.5 -o $@ --vtk --mesh --quiet
# paper B: training pairs from the high-res run's frames 0-7 and held-out pairs from frames 8-10
# (low-res input by down-sampling, r = 8), both variants of Table 1 trained briefly (half-width
# networks), Table 1 on the held-out pairs, the low-res run upsampled through the temporally
# coherent decomposition, and the decomposition itself
# the high-res run at 200 fps (41 frames): its targets move 0.06 patch radii per frame (95th
# percentile), under pc-patch's 0.1 (at 50 fps: 0.21, warned, and the temporal terms of Table 1
# 4-28x higher); training pairs from frames 0-31, held-out pairs from 32-40
PB_PAIRS   := --factor 8 --k-max 128 --n-max 1024 --patches-per-frame 2
PB_FIT     := --epochs 8 --width-scale 0.5 --quiet
$(OUT)/pairs3d.npz: $(OUT)/dam3d-high/frames.pvd | $(BIN)/pc-patch
	$(BIN)/pc-patch pairs $(OUT)/dam3d-high $(PB_PAIRS) --frames 0:32:1 -o $@ --vtk --quiet
$(OUT)/pairs3d-test.npz: $(OUT)/dam3d-high/frames.pvd | $(BIN)/pc-patch
	$(BIN)/pc-patch pairs $(OUT)/dam3d-high $(PB_PAIRS) --frames 32:41:1 --seed 1 -o $@ --quiet
$(OUT)/up3d-model/model.json: $(OUT)/pairs3d.npz $(OUT)/pairs3d-test.npz | $(BIN)/pc-upsample
	$(BIN)/pc-upsample fit $(OUT)/pairs3d.npz --val $(OUT)/pairs3d-test.npz -o $(@D) $(PB_FIT)
$(OUT)/up3d-model-pw/model.json: $(OUT)/pairs3d.npz $(OUT)/pairs3d-test.npz | $(BIN)/pc-upsample
	$(BIN)/pc-upsample fit $(OUT)/pairs3d.npz --val $(OUT)/pairs3d-test.npz -o $(@D) --variant previous-work $(PB_FIT)
$(OUT)/table1-3d.txt: $(OUT)/up3d-model/model.json $(OUT)/up3d-model-pw/model.json
	$(BIN)/pc-upsample eval --model $(OUT)/up3d-model-pw $(OUT)/pairs3d-test.npz > $@
	$(BIN)/pc-upsample eval --model $(OUT)/up3d-model $(OUT)/pairs3d-test.npz --plot $(OUT)/up3d-curves.png | tail -n 1 >> $@
# the upsampled run uses the shipped model liquid-3d (make paper-b-3d's, models/liquid-3d: trained
# at input spacing 0.005715, scaled to the low-res run's 0.01143); the demo's small models give
# Table 1 and the previous-work row of the jitter table
SHIPPED_3D := models/liquid-3d/model.json
$(OUT)/up3d/frames.pvd: $(SHIPPED_3D) $(OUT)/dam3d-low/frames.pvd | $(BIN)/pc-upsample
	$(BIN)/pc-upsample run --model liquid-3d $(OUT)/dam3d-low -o $(@D) --vtk --quiet
# the same run as the paper hands points over (one patch per point, no steady filter), and the
# previous-work model (no temporal loss), for the jitter table
$(OUT)/up3d-switch/frames.pvd: $(SHIPPED_3D) $(OUT)/dam3d-low/frames.pvd | $(BIN)/pc-upsample
	$(BIN)/pc-upsample run --model liquid-3d $(OUT)/dam3d-low -o $(@D) --transitions switch --steady 0 --vtk --quiet
$(OUT)/up3d-pw/frames.pvd: $(OUT)/up3d-model-pw/model.json $(OUT)/dam3d-low/frames.pvd
	$(BIN)/pc-upsample run --model $(OUT)/up3d-model-pw $(OUT)/dam3d-low -o $(@D) --transitions switch --steady 0 --vtk --quiet
$(OUT)/patches3d/patches.json: $(OUT)/dam3d-low/frames.pvd | $(BIN)/pc-patch
	$(BIN)/pc-patch decompose $(OUT)/dam3d-low -o $(@D) --vtk --quiet
# a surface mesh of the high-res dam break's last frame (from its SDF)
$(OUT)/dam3d-high-sdf.npz: $(OUT)/dam3d-high/frames.pvd | $(BIN)/sdf-from-particles
	$(BIN)/sdf-from-particles $(OUT)/dam3d-high/frame_00040.npz --res 96 --mesh $(OUT)/dam3d-high-surface.vtp -o $@ --vtk --quiet
# numbers: the high-res dam break's front against Martin & Moyce, the two resolutions' clouds
$(OUT)/dam3d-high-sim.csv: $(OUT)/dam3d-high/frames.pvd | $(BIN)/eval-metrics
	$(BIN)/eval-metrics sim $(OUT)/dam3d-high --csv $@ --plot $(OUT)/dam3d-high-front.png > /dev/null

DEMO_FILES := $(DEMO_RUNS) $(OUT)/dam3d-low/frames.pvd $(OUT)/dam3d-high/frames.pvd $(OUT)/sdf2d/sdf.stamp $(OUT)/dam3d-low-4d.npz $(OUT)/dam3d-high-sim.csv $(OUT)/defo2d-beta11.npz $(OUT)/eval2d.txt $(OUT)/gen2d.npz $(OUT)/pairs3d.npz $(OUT)/patches3d/patches.json $(OUT)/table1-3d.txt $(OUT)/up3d/frames.pvd $(OUT)/up3d-switch/frames.pvd $(OUT)/up3d-pw/frames.pvd $(OUT)/dam3d-high-sdf.npz
# every file of the demo; `make -q demo-data` tells whether all are up to date
demo-data: $(DEMO_FILES)
demo: demo-data
	@echo
	@echo "make demo: simulations and SDFs done; open these in ParaView:"
	@for f in $(DEMO_RUNS) $(OUT)/dam3d-low/frames.pvd $(OUT)/dam3d-high/frames.pvd; do echo "  $$f"; done
	@echo "  $(OUT)/sdf2d/run_*/sdf.pvd   (the SDFs of the 16 runs)"
	@echo "  $(OUT)/dam3d-low-4d.pvd   (the 4D SDF, one 3D slice per time step)"
	@echo "  $(OUT)/defos2d/u_1.vti u_2.vti psi_1.vti psi_2.vti   (end-point deformations, surfaces reached)"
	@echo "  $(OUT)/defo2d-beta11.vti   (psi0 deformed with beta = (1, 1))"
	@echo "  $(OUT)/gen2d.vti, gen2d_surface.vtp   (defo-train's SDF for alpha = (0.5, 0.5), its zero contour)"
	@echo "  $(OUT)/dam3d-high-sdf.vti, dam3d-high-surface.vtp   (the high-res dam break's last frame: SDF, surface mesh)"
	@echo "  $(OUT)/pairs3d_sample.vtp   (training pairs: role 0 input, 1 target)"
	@echo "  $(OUT)/patches3d/points.pvd, centres.pvd   (the low-res run coloured by patch)"
	@echo "  $(OUT)/up3d/frames.pvd   (the low-res run upsampled by pc-upsample, r = 8; colour by velocity)"
	@echo "  $(OUT)/up3d-curves.png   (the upsampler's training curves: L, validation L_S, L_EV, L_EA, L_M per epoch)"
	@echo
	@echo "make demo: dam break (high res) per frame: front x/a against Martin & Moyce's measured front at T = t sqrt(2g/a)"
	@echo "           ($(OUT)/dam3d-high-sim.csv; plotted in $(OUT)/dam3d-high-front.png):"
	@awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) c[$$i] = i; printf "  %-10s %-10s %-10s %-18s %s\n", "time", "T", "front", "Martin & Moyce", "column height"; next } \
	  (NR - 2) % 4 == 0 { printf "  %-10s %-10s %-10s %-18s %s\n", $$c["time"], $$c["t_dimensionless"], $$c["front"], ($$c["front_martin_moyce"] == "" ? "-" : $$c["front_martin_moyce"]), $$c["column_height"] }' $(OUT)/dam3d-high-sim.csv
	@echo "  (the 3D run is 10 particles across the column; Martin & Moyce measured a 2.25 in column, n^2 = 2, to T = 3.33)"
	@echo "make demo: paper A's pre-computed deformations with beta = (1, 1) against the corner alpha = (1, 1)"
	@echo "           they were made for (l2_tanh_relative: the loss as a fraction of the undeformed psi0's):"
	@$(BIN)/eval-metrics sdf $(OUT)/defo2d-beta11.npz $(OUT)/sdf2d/run_00015/sdf_00010.npz --baseline $(OUT)/sdf2d/run_00000/sdf_00010.npz | sed 's/^/  /'
	@echo "  (l2 = 1/2 sum over nodes of (psi - phi)^2 in m^2, l2_tanh the same on tanh(./w) (paper A, Eq. 2), *_relative: as a"
	@echo "  fraction of the undeformed psi0's; volume_a/b: the deformed and the target liquid's area in m^2 (2D); iou of the"
	@echo "  two; surface_mean/max: distance in m between the two zero level sets; the tank is 1 m wide, a cell about 0.016 m)"
	@echo "  what it shows: the share of psi0's loss that the deformations leave against the corner they were made for"
	@echo "  (l2_tanh_relative, well under 1 when the flow reached the target) and how close the two surfaces come"
	@echo "make demo: paper A's fig. 4 ablation (defo-train eval; $(OUT)/eval2d.txt):"; sed 's/^/  /' $(OUT)/eval2d.txt
	@echo "  (paper A, Liquid 2D: parameter network 59.4%, full 26.6%; make paper-a-2d runs a 20 x 20 sweep)"
	@echo "  what it shows: the deformation network takes the loss well below the parameter network's alone;"
	@echo "  PCA wins at this scale because it projects each held-out SDF onto a basis of only 13 training SDFs"
	@echo "  (it sees the answer); on make paper-a-2d's 400 runs the full method beats PCA (BENCHMARKS.md, fig. 4)"
	@echo "make demo: paper B's training pairs ($(OUT)/pairs3d.npz, held out: pairs3d-test.npz) and patch decomposition:"
	@python3 -c "import numpy as np; z = np.load('$(OUT)/pairs3d.npz'); print('  %d pairs, x %s, y %s, mean k %.1f, mean n %.1f' % (len(z['radius']), z['x'].shape, z['y'].shape, z['k'].mean(), z['n'].mean()))"
	@python3 -c "import json; m = json.load(open('$(OUT)/patches3d/patches.json')); print('  %d frames decomposed, patch radius %.4f' % (len(m['frames']), m['radius']))"
	@echo "make demo: paper B's Table 1 on the held-out pairs (8 epochs, half-width networks; $(OUT)/table1-3d.txt):"
	@sed 's/^/  /' $(OUT)/table1-3d.txt
	@echo "  (paper B, 3D: previous work 0.0948 0.494 10.558 0.325 1.299 0.19 0.365; full 0.0346 0.00406 3.848 8.04e-4 2.0e-6 0.00179 7.09e-4)"
	@echo "  what it shows: the full method wins every term but L_M (previous work's fixed n_max outputs spread over"
	@echo "  the patch: no masking, L_N 0.5), its temporal terms L_2V, L_EV, L_EA 2-16x below previous work's and of"
	@echo "  the paper's size; 8 epochs on 60 pairs of one small run (high-res at 200 fps) leave L_2A above it"
	@python3 -c "import json; m = json.load(open('$(OUT)/up3d/meta.json')); print('  upsampled run: $(OUT)/up3d (%s with the shipped model liquid-3d scaled %.2fx, spacing %.4f)' % (m['tool'], m['settings']['model_scale'], m['spacing']))"
	@echo "make demo: paper B's tranquility: each output point's motion against the liquid's around its source"
	@echo "           (eval-metrics jitter; output spacings per frame; a jump: > 0.5; owner: the patch it came from):"
	@python3 scripts/jitter_table.py $(BIN)/eval-metrics $(OUT)/dam3d-low "previous work (small, no temporal loss)=$(OUT)/up3d-pw" \
	  "liquid-3d, patches switched (the paper)=$(OUT)/up3d-switch" "liquid-3d, seamless + steady (default)=$(OUT)/up3d" \
	  --clean $(OUT)/dam3d-high | sed 's/^/  /'
	@echo "  what it shows: the shipped model, trained with the temporal loss, moves the output less against the"
	@echo "  liquid than the small previous-work model; the seamless, steady hand-over removes most jumps, above"
	@echo "  all where points change patch; at 50 fps and 250 particles the liquid moves most of a patch radius per"
	@echo "  frame, so some remain (make seams-3d: at the models' 400 fps). The high-res run is no reference for"
	@echo "  jitter: the low-res input diverges from it"

# paper B, Table 1: training pairs from high-res runs (low-res input by Poisson-disk
# down-sampling after smoothing, as the paper does), both variants trained with the paper's
# settings, then Table 1 on held-out pairs. 2D: one dam break written at 200 fps (at 50 fps the
# liquid moves up to 0.9 patch radii per frame and the temporal terms stay 10x above the
# paper's), patch radius 5 low-res spacings so that k_max = 100 fits a full patch, r = 9,
# γ = μ = 10, batch 16, 5 epochs, held out: the last fifth of the frames. 3D: below.
PB2 := $(OUT)/paper-b-2d
PB3 := $(OUT)/paper-b-3d
# (sph-sim writes frames.pvd only with --vtk: a stamp marks a finished run)
$(PB2)/hi.stamp: | $(BIN)/sph-sim
	$(BIN)/sph-sim --scene dam-break-2d --spacing 0.00142875 --duration 1.5 --fps 200 -o $(PB2)/hi --quiet
	touch $@
# 3D: six high-res runs (spacing 0.0028575, 1 s written at 400 fps: at 200 fps their targets
# moved 0.11-0.18 patch radii per frame at the 95th percentile, above pc-patch's 0.1 warning, and
# the held-out temporal terms stayed 2x the paper's): five train (dam breaks of three aspects, a
# drop into a pool, a column falling down two steps), a fourth aspect of dam break is held out
# (pairs from a simulation not trained on)
$(PB3)/dam.stamp: | $(BIN)/sph-sim
	$(BIN)/sph-sim --scene dam-break-3d --spacing 0.0028575 --duration 1.0 --fps 400 -o $(PB3)/dam --quiet
	touch $@
$(PB3)/%.stamp: testdata/paper_b_3d_%.json | $(BIN)/sph-sim
	$(BIN)/sph-sim --scene-file $< -o $(PB3)/$* --quiet
	touch $@
$(PB2)/pairs.npz: $(PB2)/hi.stamp | $(BIN)/pc-patch
	$(BIN)/pc-patch pairs $(PB2)/hi --factor 9 --radius-cells 5 --k-max 100 --n-max 900 --patches-per-frame 6 --frames 0:240:1 -o $@ --quiet
$(PB2)/test.npz: $(PB2)/hi.stamp | $(BIN)/pc-patch
	$(BIN)/pc-patch pairs $(PB2)/hi --factor 9 --radius-cells 5 --k-max 100 --n-max 900 --patches-per-frame 6 --frames 240:301:1 --seed 1 -o $@ --quiet
# the paper's 3D patches: diameter 6 low-res spacings, k_max 1280, n_max 10240 (r = 8); 3 per
# frame of the 400 frames of each training run (6,000 pairs), 1 per frame of the held-out run
# (every frame: the triplets t − S, t, t + S of --frames A:B:S would span S frames).
# Previous work has no masking and pays for k_max padded points (4.3 s a step at 1280): it gets
# the same patches padded to 128 points, which no patch exceeds (pc-patch warns if one would)
PB3_PAIRS = --factor 8 --radius-cells 3 --quiet
$(PB3)/%-pairs.npz: $(PB3)/%.stamp | $(BIN)/pc-patch
	$(BIN)/pc-patch pairs $(PB3)/$* $(PB3_PAIRS) --k-max 1280 --n-max 10240 --patches-per-frame $(PB3_PER_FRAME) --frames 0:401:1 -o $@
$(PB3)/%-pairs128.npz: $(PB3)/%.stamp | $(BIN)/pc-patch
	$(BIN)/pc-patch pairs $(PB3)/$* $(PB3_PAIRS) --k-max 128 --n-max 1024 --patches-per-frame $(PB3_PER_FRAME) --frames 0:401:1 -o $@
$(PB3)/%-test.npz: $(PB3)/%.stamp | $(BIN)/pc-patch
	$(BIN)/pc-patch pairs $(PB3)/$* $(PB3_PAIRS) --k-max 1280 --n-max 10240 --patches-per-frame 1 --frames 0:401:1 --seed 1 -o $@
$(PB3)/%-test128.npz: $(PB3)/%.stamp | $(BIN)/pc-patch
	$(BIN)/pc-patch pairs $(PB3)/$* $(PB3_PAIRS) --k-max 128 --n-max 1024 --patches-per-frame 1 --frames 0:401:1 --seed 1 -o $@
PB3_PER_FRAME = 3
PB3_TRAIN := $(PB3)/dam-pairs.npz $(PB3)/dam_wide-pairs.npz $(PB3)/column-pairs.npz \
  $(PB3)/drop-pairs.npz $(PB3)/stairs-pairs.npz
PB3_TRAIN128 := $(PB3_TRAIN:-pairs.npz=-pairs128.npz)
$(PB2)/%/model.json: $(PB2)/pairs.npz $(PB2)/test.npz | $(BIN)/pc-upsample
	$(BIN)/pc-upsample fit $(PB2)/pairs.npz --val $(PB2)/test.npz -o $(@D) --variant $* --epochs 5 --batch 16 --quiet
# both with the paper's 3D settings (r = 8, γ = μ = 5, ν = 0.001, batch 4, appendix-B widths);
# previous work (0.53 s a step against 0.13) for fewer epochs, to stay within 2 hours
$(PB3)/full/model.json: $(PB3_TRAIN) $(PB3)/tall-test.npz | $(BIN)/pc-upsample
	$(BIN)/pc-upsample fit $(PB3_TRAIN) --val $(PB3)/tall-test.npz -o $(@D) --variant full --epochs 4 --batch 4 --quiet
$(PB3)/previous-work/model.json: $(PB3_TRAIN128) $(PB3)/tall-test128.npz | $(BIN)/pc-upsample
	$(BIN)/pc-upsample fit $(PB3_TRAIN128) --val $(PB3)/tall-test128.npz -o $(@D) --variant previous-work --epochs 2 --batch 4 --quiet
$(PB3)/table1.txt: $(PB3)/previous-work/model.json $(PB3)/full/model.json
	$(BIN)/pc-upsample eval --model $(PB3)/previous-work $(PB3)/tall-test128.npz > $@
	$(BIN)/pc-upsample eval --model $(PB3)/full $(PB3)/tall-test.npz --plot $(PB3)/curves.png | tail -n 1 >> $@
$(PB2)/table1.txt: $(PB2)/previous-work/model.json $(PB2)/full/model.json
	$(BIN)/pc-upsample eval --model $(PB2)/previous-work $(PB2)/test.npz > $@
	$(BIN)/pc-upsample eval --model $(PB2)/full $(PB2)/test.npz --plot $(PB2)/curves.png | tail -n 1 >> $@
paper-b-2d: $(PB2)/table1.txt
	@cat $<
	@echo "paper B, 2D: previous work 0.0784 0.329 5.499 0.1 0.402 0.107 0.214; full 0.0487 0.00116 3.0307 2.1e-05 1.0e-06 6.52e-04 1.46e-04"
paper-b-3d: $(PB3)/table1.txt
	@cat $<
	@echo "paper B, 3D: previous work 0.0948 0.494 10.558 0.325 1.299 0.19 0.365; full 0.0346 0.00406 3.848 8.04e-4 2.0e-6 0.00179 7.09e-4"
paper-b: paper-b-2d paper-b-3d

# paper B's fig. 7 (appendix C): the latent code at the centre of patches that follow 100
# particles over 50 frames of a longer low-res dam break, for the demo's full model and the same
# model trained without the temporal losses (γ = μ = 0), in frame order and shuffled
FIG7 := $(OUT)/fig7
$(FIG7)/lo/frames.pvd: | $(BIN)/sph-sim
	$(BIN)/sph-sim --scene dam-break-3d --spacing 0.01143 --duration 1.0 --fps 50 -o $(@D) --vtk --quiet
$(FIG7)/no-temporal/model.json: $(OUT)/pairs3d.npz $(OUT)/pairs3d-test.npz | $(BIN)/pc-upsample
	$(BIN)/pc-upsample fit $(OUT)/pairs3d.npz --val $(OUT)/pairs3d-test.npz -o $(@D) --gamma 0 --mu 0 $(PB_FIT)
$(FIG7)/table.txt: $(OUT)/up3d-model/model.json $(FIG7)/no-temporal/model.json $(FIG7)/lo/frames.pvd | $(BIN)/eval-metrics
	@set -e; for m in with:$(OUT)/up3d-model without:$(FIG7)/no-temporal; do \
	  for order in ordered shuffled; do \
	    flag=$$([ $$order = shuffled ] && echo --shuffle-frames || true); \
	    $(BIN)/pc-upsample latent --model $${m#*:} $(FIG7)/lo --frames 0:50 --sequences 100 $$flag -o $(FIG7)/latent-$${m%%:*}-$$order.npy --quiet; \
	  done; \
	done
	@{ echo "| latent temporal frequency ∫ x·f(x) dx (appendix C read literally; 5-95% bootstrap over the 100 sequences) | frames in order | frames shuffled | per-dimension mean frequency, in order |"; \
	  echo "|---|---|---|---|"; \
	  for v in with without; do \
	    fmt="import json,sys; r = json.load(sys.stdin); print('%.1f [%.1f, %.1f]' % (r['latent_frequency'], *r['interval']))"; \
	    a=$$($(BIN)/eval-metrics latent $(FIG7)/latent-$$v-ordered.npy --json | python3 -c "$$fmt"); \
	    b=$$($(BIN)/eval-metrics latent $(FIG7)/latent-$$v-shuffled.npy --json | python3 -c "$$fmt"); \
	    c=$$($(BIN)/eval-metrics latent $(FIG7)/latent-$$v-ordered.npy --json | python3 -c "import json,sys; print('%.2f' % json.load(sys.stdin)['mean_frequency_per_dimension'])"); \
	    echo "| ours, $$v temporal loss | $$a | $$b | $$c |"; \
	  done; \
	  echo "| paper, with temporal loss | 16.98 | 28.44 | - |"; \
	  echo "| paper, without temporal loss | 36.56 | 35.24 | - |"; } > $@
	$(BIN)/eval-metrics latent $(FIG7)/latent-with-ordered.npy $(FIG7)/latent-without-ordered.npy \
	  $(FIG7)/latent-with-shuffled.npy $(FIG7)/latent-without-shuffled.npy --plot $(FIG7)/fig7.png > /dev/null
fig7: $(FIG7)/table.txt
	@cat $<
	@echo "make fig7: the four spectra f(x) (paper B, fig. 7b) in $(FIG7)/fig7.png"
	@echo "what it shows: read as appendix C says, the code of the model with temporal loss changes more slowly"
	@echo "  over the sequences' average than without; per sequence (the per-dimension mean frequency) the two differ"
	@echo "  little: the average over 100 patches cancels what varies between them (docs/pc-upsample.md, fig. 7)"
# paper B, Table 2: the demo's 3D model (temporal losses, γ = μ = 5) and fig. 7's model without
# them (γ = μ = 0), both trained on the dam break's liquid only, applied to a procedural moving
# surface (pc-patch surface: three deforming, spinning blobs, 100 frames at 50 fps) sampled at
# the models' input spacing (their patch radius / 3: patches hold as many input points as in
# training), against its dense ground truth (docs/pc-patch.md "surface"); both models as run
# by default (seamless, steady) and as the paper hands points over (switch, no steady filter)
T2 := $(OUT)/table2
$(T2)/surface/lo/meta.json: $(OUT)/up3d-model/model.json | $(BIN)/pc-patch
	$(BIN)/pc-patch surface -o $(T2)/surface --frames 100 \
	  --spacing $$(python3 -c "import json; print(json.load(open('$<'))['radius'] / 3)") --vtk --quiet
$(T2)/with/frames.pvd: $(OUT)/up3d-model/model.json $(T2)/surface/lo/meta.json | $(BIN)/pc-upsample
	$(BIN)/pc-upsample run --model $(OUT)/up3d-model $(T2)/surface/lo -o $(@D) --vtk --quiet
$(T2)/without/frames.pvd: $(FIG7)/no-temporal/model.json $(T2)/surface/lo/meta.json | $(BIN)/pc-upsample
	$(BIN)/pc-upsample run --model $(FIG7)/no-temporal $(T2)/surface/lo -o $(@D) --vtk --quiet
$(T2)/with-switch/frames.pvd: $(OUT)/up3d-model/model.json $(T2)/surface/lo/meta.json | $(BIN)/pc-upsample
	$(BIN)/pc-upsample run --model $(OUT)/up3d-model $(T2)/surface/lo -o $(@D) --transitions switch --steady 0 --vtk --quiet
$(T2)/without-switch/frames.pvd: $(FIG7)/no-temporal/model.json $(T2)/surface/lo/meta.json | $(BIN)/pc-upsample
	$(BIN)/pc-upsample run --model $(FIG7)/no-temporal $(T2)/surface/lo -o $(@D) --transitions switch --steady 0 --vtk --quiet
T2_RUNS := $(T2)/with/frames.pvd $(T2)/without/frames.pvd $(T2)/with-switch/frames.pvd $(T2)/without-switch/frames.pvd
$(T2)/table.txt: $(T2_RUNS) | $(BIN)/eval-metrics
	{ echo "the networks alone, points switched between patches as in the paper (--transitions switch --steady 0):"; \
	  python3 scripts/table2.py $(BIN)/eval-metrics $(T2)/surface/truth low-res=$(T2)/surface/lo \
	    without=$(T2)/without-switch with=$(T2)/with-switch --ratio without,with; \
	  echo "as pc-upsample runs by default (seamless transitions, steady outputs):"; \
	  python3 scripts/table2.py $(BIN)/eval-metrics $(T2)/surface/truth \
	    without=$(T2)/without with=$(T2)/with --ratio without,with; \
	  echo "jitter against the surface's motion (eval-metrics jitter, output spacings per frame):"; \
	  python3 scripts/jitter_table.py $(BIN)/eval-metrics $(T2)/surface/lo \
	    "without, switched=$(T2)/without-switch" "with, switched=$(T2)/with-switch" \
	    "without, seamless + steady=$(T2)/without" "with, seamless + steady=$(T2)/with"; } > $@
table2: $(T2)/table.txt
	@cat $<
	@echo "paper B, Table 2 (w/o -> with): velocity error 0.043 -> 0.024 (1.8x), acceleration 0.078 -> 0.043 (1.8x),"
	@echo "  density d1 variance 0.016 -> 0.00013 (120x), d2 variance 0.038 -> 0.00017 (220x)"
	@echo "what it shows: the input is an exact sample pattern carried with the surface (no output can be steadier);"
	@echo "  the temporal loss lowers every term; the steady outputs lower them again, for both models"

# the papers' evidence as video (ParaView renders each frame, ffmpeg stacks the panels): the demo's
# dam break (low-res input | upsampled, coloured by the input point each output point came from |
# high-res run), and issue 41's hand-overs on make table2's procedural surface (the full model,
# points switched between patches as in the paper | seamless + steady, pc-upsample's default)
# (a second try: on a loaded host Xvfb can come up too late for pvpython's first connection)
VIDEO := $(OUT)/video
PV_VIDEO = $(if $(DISPLAY),,xvfb-run -a) pvpython scripts/video.py
$(VIDEO)/dam.mp4: $(OUT)/dam3d-low/frames.pvd $(OUT)/up3d/frames.pvd $(OUT)/dam3d-high/frames.pvd
	@mkdir -p $(@D)
	set -- $@ --fps 5 --color velocity "low-res input=$(OUT)/dam3d-low" "upsampled=$(OUT)/up3d" \
	  "high-res simulation=$(OUT)/dam3d-high@4"; $(PV_VIDEO) "$$@" || { sleep 3; $(PV_VIDEO) "$$@"; }
$(VIDEO)/seams.mp4: $(T2)/with-switch/frames.pvd $(T2)/with/frames.pvd
	@mkdir -p $(@D)
	set -- $@ --fps 10 "patches switched (the paper)=$(T2)/with-switch" \
	  "seamless + steady (default)=$(T2)/with"; $(PV_VIDEO) "$$@" || { sleep 3; $(PV_VIDEO) "$$@"; }
$(VIDEO)/temporal.mp4: $(T2)/without-switch/frames.pvd $(T2)/with-switch/frames.pvd
	@mkdir -p $(@D)
	set -- $@ --fps 10 "without temporal loss (gamma = mu = 0)=$(T2)/without-switch" \
	  "with temporal loss (gamma = mu = 5)=$(T2)/with-switch"; $(PV_VIDEO) "$$@" || { sleep 3; $(PV_VIDEO) "$$@"; }
PROBE = command -v ffprobe >/dev/null && for v in $^; do \
	  echo "$$v: $$(ffprobe -v error -count_frames -select_streams v:0 -show_entries stream=nb_read_frames,width,height -of csv=p=0 $$v) (frames, width, height)"; done
video: $(VIDEO)/dam.mp4 $(VIDEO)/seams.mp4 $(VIDEO)/temporal.mp4
	@$(PROBE)

# issue 41's measurement at paper-b-3d's settings (docs/pc-upsample.md "Seamless and steady"):
# make paper-b-3d's full model and the same trained without the temporal losses (γ = μ = 0), on
# a procedural surface (50 frames) and a low-res dam break (0.3 s at 400 fps, the models' training
# rate, 121 frames: at 50 fps its splashes move up to 7 input spacings a frame, beyond what a local
# motion estimate or the models follow), both at the models' input spacing (radius / 3); each model
# as run by default and switched as in the paper
SEAMS := $(OUT)/seams-3d
PB3_SPACING = $$(python3 -c "import json; print(json.load(open('$(PB3)/full/model.json'))['radius'] / 3)")
$(PB3)/no-temporal/model.json: $(PB3_TRAIN) $(PB3)/tall-test.npz | $(BIN)/pc-upsample
	$(BIN)/pc-upsample fit $(PB3_TRAIN) --val $(PB3)/tall-test.npz -o $(@D) --variant full --gamma 0 --mu 0 --epochs 4 --batch 4 --quiet
$(SEAMS)/surface/lo/meta.json: $(PB3)/full/model.json | $(BIN)/pc-patch
	$(BIN)/pc-patch surface -o $(SEAMS)/surface --frames 50 --spacing $(PB3_SPACING) --quiet
$(SEAMS)/dam/lo/meta.json: $(PB3)/full/model.json | $(BIN)/sph-sim
	$(BIN)/sph-sim --scene dam-break-3d --spacing $(PB3_SPACING) --duration 0.3 --fps 400 -o $(@D) --quiet
$(SEAMS)/%/with/meta.json: $(SEAMS)/%/lo/meta.json $(PB3)/full/model.json | $(BIN)/pc-upsample
	$(BIN)/pc-upsample run --model $(PB3)/full $(SEAMS)/$*/lo -o $(@D) --quiet
$(SEAMS)/%/without/meta.json: $(SEAMS)/%/lo/meta.json $(PB3)/no-temporal/model.json | $(BIN)/pc-upsample
	$(BIN)/pc-upsample run --model $(PB3)/no-temporal $(SEAMS)/$*/lo -o $(@D) --quiet
$(SEAMS)/%/with-switch/meta.json: $(SEAMS)/%/lo/meta.json $(PB3)/full/model.json | $(BIN)/pc-upsample
	$(BIN)/pc-upsample run --model $(PB3)/full $(SEAMS)/$*/lo -o $(@D) --transitions switch --steady 0 --quiet
$(SEAMS)/%/without-switch/meta.json: $(SEAMS)/%/lo/meta.json $(PB3)/no-temporal/model.json | $(BIN)/pc-upsample
	$(BIN)/pc-upsample run --model $(PB3)/no-temporal $(SEAMS)/$*/lo -o $(@D) --transitions switch --steady 0 --quiet
SEAMS_RUNS := $(foreach d,surface dam,$(foreach r,with without with-switch without-switch,$(SEAMS)/$(d)/$(r)/meta.json))
$(SEAMS)/table.txt: $(SEAMS_RUNS) | $(BIN)/eval-metrics
	{ echo "procedural surface, Table 2, the networks alone, points switched between patches as in the paper:"; \
	  python3 scripts/table2.py $(BIN)/eval-metrics $(SEAMS)/surface/truth low-res=$(SEAMS)/surface/lo \
	    without=$(SEAMS)/surface/without-switch with=$(SEAMS)/surface/with-switch --ratio without,with; \
	  echo "procedural surface, Table 2, as pc-upsample runs by default (seamless transitions, steady outputs):"; \
	  python3 scripts/table2.py $(BIN)/eval-metrics $(SEAMS)/surface/truth \
	    without=$(SEAMS)/surface/without with=$(SEAMS)/surface/with --ratio without,with; \
	  for d in surface dam; do \
	    echo "$$d, jitter against the input's local motion (eval-metrics jitter, output spacings per frame):"; \
	    python3 scripts/jitter_table.py $(BIN)/eval-metrics $(SEAMS)/$$d/lo \
	      "without, switched=$(SEAMS)/$$d/without-switch" "with, switched=$(SEAMS)/$$d/with-switch" \
	      "without, seamless + steady=$(SEAMS)/$$d/without" "with, seamless + steady=$(SEAMS)/$$d/with"; \
	  done; } > $@
seams-3d: $(SEAMS)/table.txt
	@cat $<
	@echo "what it shows: the hand-overs and the wobble of paper-b-3d's models, switched as in the paper and as"
	@echo "  pc-upsample runs by default; issue 41's goals: jumps <= 0.2%, median jitter <= 1/2 of switched,"
	@echo "  Table 2 velocity/acceleration <= 1/2 and densities <= 1/3 of switched (with temporal loss)"

.PRECIOUS: $(PB2)/hi.stamp $(PB2)/%/model.json $(PB3)/%.stamp $(PB3)/%-pairs.npz $(PB3)/%-pairs128.npz $(PB3)/%-test.npz $(PB3)/%-test128.npz

# paper A, 2D: a 20 x 20 sweep of drop-2d (drop x and size), the SDF of frame 10 of every run
# (64^2), end-point deformations on 33^2, both networks, and fig. 4's ablation on the held-out
# tenth of the sweep, next to the paper's numbers
# PA_ADVECTION=fused (or two-pass) trains paper A's models of paper-a-2d, -4d and -stairs in that
# form (default: fit's, two-pass); use another OUT to keep both
PA_ADVECTION ?=
PA_FIT     = $(if $(PA_ADVECTION),--advection $(PA_ADVECTION))
PA2       := $(OUT)/paper-a-2d
PA2_SWEEP := testdata/paper_a_drop2d_sweep.json
$(PA2)/runs.stamp: $(PA2_SWEEP) | $(BIN)/sph-sim
	seq 0 399 | xargs -P 2 -I{} $(BIN)/sph-sim sweep $(PA2_SWEEP) --index {} -o $(PA2)/runs --quiet
	touch $@
$(PA2)/sdfs.stamp: $(PA2)/runs.stamp | $(BIN)/sdf-from-particles
	$(BIN)/sdf-from-particles $(PA2)/runs --frames 10:11 --res 64 -o $(PA2)/sdfs --quiet
	touch $@
$(PA2)/aligned/deformations.json: $(PA2)/sdfs.stamp | $(BIN)/optical-flow-defo
	$(BIN)/optical-flow-defo endpoints --corners-from $(PA2)/sdfs --res 33 -o $(PA2)/defos --vtk --quiet
	$(BIN)/optical-flow-defo align $(PA2)/defos -o $(PA2)/aligned --vtk --quiet
$(PA2)/model/model.json: $(PA2)/aligned/deformations.json | $(BIN)/defo-train
	$(BIN)/defo-train fit $(PA2)/sdfs --psi0 $(PA2)/sdfs/run_00000/sdf_00010.npz --aligned $(PA2)/aligned \
	  -o $(PA2)/model --steps-param 4000 --steps-defo 2000 --batch 8 --quiet $(PA_FIT)
$(PA2)/eval.txt: $(PA2)/model/model.json
	$(BIN)/defo-train eval --model $(PA2)/model $(PA2)/sdfs > $@
paper-a-2d: $(PA2)/eval.txt
	@cat $(PA2)/eval.txt
	@echo "paper A (Liquid 2D, 2156 samples of 100^2): parameter network 59.4%, full 26.6% of the undeformed loss"
# paper A, 4D: a 3 x 3 x 3 sweep of drop-3d (drop x, y, size; the size range reversed so that
# psi0, alpha = 0, is the largest drop in one corner, as in the paper), each run a 40^4 space-time SDF,
# end-point deformations on 28^4 (on 20^4 u_1 and u_2 removed only 44% and 48% of their corners' loss:
# optical-flow-defo warned; 28^4: 56%, 55%, 67%), a 12^4 refinement field (the paper: 5 x 5 x 5 and more at 40^4
# with 10^4; this is what fits 2 cores in minutes)
PA4       := $(OUT)/paper-a-4d
PA4_SWEEP := testdata/paper_a_drop3d_sweep.json
PA4_STEPS_PARAM ?= 600
PA4_STEPS_DEFO  ?= 300
$(PA4)/runs.stamp: $(PA4_SWEEP) | $(BIN)/sph-sim
	seq 0 $$(( $$(python3 -c "import json,math; print(math.prod(p['steps'] for p in json.load(open('$(PA4_SWEEP)'))['params']))") - 1 )) | xargs -P 1 -I{} $(BIN)/sph-sim sweep $(PA4_SWEEP) --index {} -o $(PA4)/runs --quiet
	touch $@
$(PA4)/sdfs.stamp: $(PA4)/runs.stamp | $(BIN)/sdf-from-particles
	$(BIN)/sdf-from-particles $(PA4)/runs --stack --res 40 --res-t 40 -o $(PA4)/sdfs --quiet
	touch $@
$(PA4)/aligned/deformations.json: $(PA4)/sdfs.stamp | $(BIN)/optical-flow-defo
	$(BIN)/optical-flow-defo endpoints --corners-from $(PA4)/sdfs --res 28 -o $(PA4)/defos --quiet
	$(BIN)/optical-flow-defo align $(PA4)/defos -o $(PA4)/aligned --vtk --quiet
$(PA4)/model/model.json: $(PA4)/aligned/deformations.json | $(BIN)/defo-train
	$(BIN)/defo-train fit $(PA4)/sdfs --psi0 $(PA4)/sdfs/run_00000.npz --aligned $(PA4)/aligned \
	  -o $(PA4)/model --steps-param $(PA4_STEPS_PARAM) --steps-defo $(PA4_STEPS_DEFO) --batch 2 --defo-res 10 --val-fraction 0.2 --quiet $(PA_FIT)
$(PA4)/eval.txt: $(PA4)/model/model.json
	$(BIN)/defo-train eval --model $(PA4)/model $(PA4)/sdfs > $@
paper-a-4d: $(PA4)/eval.txt
	@cat $(PA4)/eval.txt
	@echo "paper A (Drop 4D, 1764 SDFs of 40^4): parameter network 55.6%, full 22.2% of the undeformed loss"
# paper A's 4D drop model (make paper-a-4d) generating two new alpha, their surfaces over the 40
# time nodes side by side (defo-train generate --mesh: one surface per time node)
PA4_VIDEO_ALPHA := 0.2,0.8,0.3 0.9,0.1,0.9
$(VIDEO)/drop4d.mp4: $(PA4)/model/model.json | $(BIN)/defo-train
	@mkdir -p $(VIDEO)/drop4d
	set -- $@ --fps 10 --box $$(python3 -c "import json; t = json.load(open('$(PA4)/model/model.json'))['tank']; print(','.join(map(str, t['min'] + t['max'])))"); \
	k=0; for a in $(PA4_VIDEO_ALPHA); do k=$$((k + 1)); \
	  $(BIN)/defo-train generate --model $(PA4)/model --alpha $$a -o $(VIDEO)/drop4d/gen$$k.npz --mesh --quiet || exit 1; \
	  set -- "$$@" "generated for alpha $$a=$(VIDEO)/drop4d/gen$$k""_surface.pvd"; done; \
	$(PV_VIDEO) "$$@" || { sleep 3; $(PV_VIDEO) "$$@"; }
video-4d: $(VIDEO)/drop4d.mp4
	@$(PROBE)
# paper A, stairs (section 5, figs. 4 and 9): a 5 x 5 x 5 stairs-3d sweep (divider wall, upper
# step, lower step), inflow in a corner and a sink, 2.5 s at 20 fps; each run a 67 x 43 x 43 x 50
# space-time SDF (6.2M nodes, the paper's 50^4 = 6.25M on this 1.0 x 0.6 x 0.6 m tank), end-point
# deformations on 25^4 and a 15^4 refinement field as in the paper; the fig. 4 ablation on the
# held-out fifth of the sweep and a held-out figure. PAS_SWEEP, PAS_STEPS_PARAM/DEFO change it.
PAS       := $(OUT)/paper-a-stairs
PAS_SWEEP := testdata/paper_a_stairs_sweep.json
PAS_STEPS_PARAM ?= 400
PAS_STEPS_DEFO  ?= 1000
$(PAS)/runs.stamp: $(PAS_SWEEP) | $(BIN)/sph-sim
	seq 0 $$(( $$(python3 -c "import json,math; print(math.prod(p['steps'] for p in json.load(open('$(PAS_SWEEP)'))['params']))") - 1 )) | xargs -P 2 -I{} $(BIN)/sph-sim sweep $(PAS_SWEEP) --index {} -o $(PAS)/runs --threads 1 --quiet
	touch $@
$(PAS)/sdfs.stamp: $(PAS)/runs.stamp | $(BIN)/sdf-from-particles
	$(BIN)/sdf-from-particles $(PAS)/runs --stack --res 66 --res-t 50 -o $(PAS)/sdfs --quiet
	touch $@
$(PAS)/aligned/deformations.json: $(PAS)/sdfs.stamp | $(BIN)/optical-flow-defo
	$(BIN)/optical-flow-defo endpoints --corners-from $(PAS)/sdfs --res 25 -o $(PAS)/defos
	$(BIN)/optical-flow-defo align $(PAS)/defos -o $(PAS)/aligned --quiet
$(PAS)/model/model.json: $(PAS)/aligned/deformations.json | $(BIN)/defo-train
	$(BIN)/defo-train fit $(PAS)/sdfs --psi0 $(PAS)/sdfs/run_00000.npz --aligned $(PAS)/aligned \
	  -o $(PAS)/model --steps-param $(PAS_STEPS_PARAM) --steps-defo $(PAS_STEPS_DEFO) --batch 2 --defo-res 15 --val-fraction 0.2 --quiet $(PA_FIT)
$(PAS)/eval.txt: $(PAS)/model/model.json
	$(BIN)/defo-train eval --model $(PAS)/model $(PAS)/sdfs > $@
# generated against simulated zero contours of the held-out run farthest from psi0 (largest α sum),
# on a slice through the back lane
$(PAS)/heldout.png: $(PAS)/model/model.json
	scripts/heldout_figure.sh $(BIN) $(PAS)/model $(PAS)/sdfs $@ 0.75 14,21,28,35,42,49
paper-a-stairs: $(PAS)/eval.txt $(PAS)/heldout.png
	@cat $(PAS)/eval.txt
	@echo "paper A (Stairs 4D, 1331 SDFs of 50^4): full 31.3% of the undeformed loss"
	@echo "make paper-a-stairs: held-out figure $(PAS)/heldout.png"
paper-a: paper-a-2d paper-a-4d paper-a-stairs

# paper A's interactive app in the browser: the shipped 4D drop model (make paper-a-4d's, packed;
# EXPLORE_MODEL=demo-out/paper-a-4d/model for a freshly trained one)
EXPLORE_PORT ?= 8470
EXPLORE_MODEL ?= drop-4d
explore: | $(BIN)/defo-train
	@echo "make explore: open the URL below in a browser; Ctrl-C stops the server"
	$(BIN)/defo-train serve --model $(EXPLORE_MODEL) --port $(EXPLORE_PORT)
# the page's own benchmark in headless Chromium: 100 alpha changes, then playback
bench-serve: | $(BIN)/defo-train
	python3 scripts/serve_page.py $(BIN)/defo-train $(EXPLORE_MODEL) bench 100
	python3 scripts/serve_page.py $(BIN)/defo-train $(EXPLORE_MODEL) drag 5
bench: bench-io bench-sph

bench-sph: | $(BIN)/sph-sim
	scripts/bench_sph.sh $(BIN)/sph-sim

# SPLISHSPLASH_SRC: a SPlisHSPlasH source tree; SPLISHSPLASH_DEPS: a directory with the source
# trees of CompactNSearch, Discregrid, GenericParameters and PositionBasedDynamics (no network
# needed; see the script's header)
SPLISHSPLASH_SRC  ?=
SPLISHSPLASH_DEPS ?=
bench-sph-vs-splishsplash: | $(BIN)/sph-sim
	@test -n "$(SPLISHSPLASH_SRC)" -a -n "$(SPLISHSPLASH_DEPS)" || { echo "make bench-sph-vs-splishsplash: set SPLISHSPLASH_SRC and SPLISHSPLASH_DEPS"; exit 2; }
	scripts/bench_sph_vs_splishsplash.sh --src $(SPLISHSPLASH_SRC) --deps $(SPLISHSPLASH_DEPS) --sph-sim $(BIN)/sph-sim --rounds 3 --sizes 0.035
	scripts/bench_sph_vs_splishsplash.sh --src $(SPLISHSPLASH_SRC) --deps $(SPLISHSPLASH_DEPS) --sph-sim $(BIN)/sph-sim --rounds 1 --sizes 0.0212

bench-io:
	$(CARGO) bench --bench io

# eval-metrics points on 10k-point clouds that differ a lot, beside POT's exact EMD at 4k
# (pip install pot), about 2 minutes
bench-emd: | $(BIN)/eval-metrics
	python3 scripts/bench_emd.py --tool $(BIN)/eval-metrics

# sdf-from-particles --sparse beside splashsurf (cargo install splashsurf; SPLASHSURF=its path)
# on a lattice sphere and box with known surfaces, and a 262k-particle dam-break frame
SPLASHSURF ?= $(shell command -v splashsurf)
$(OUT)/bench-sdf/dam/meta.json: | $(BIN)/sph-sim
	$(BIN)/sph-sim --scene dam-break-3d-bench --spacing 0.0155 --duration 0.3 --fps 10 -o $(OUT)/bench-sdf/dam --quiet
bench-sdf: $(OUT)/bench-sdf/dam/meta.json | $(BIN)/sdf-from-particles
	python3 scripts/bench_sdf.py --tool $(BIN)/sdf-from-particles $(if $(SPLASHSURF),--splashsurf $(SPLASHSURF)) \
	  --rounds 3 --dense-too --sets sphere,box,frame --frame $(OUT)/bench-sdf/dam/frame_00003.npz

bench-million: | $(BIN)/sph-sim $(BIN)/pc-patch $(BIN)/pc-upsample
	scripts/bench_million.sh $(BIN) $(OUT)/bench-million 3

clean:
	rm -rf $(OUT)
