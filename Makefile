# Two commands for a newcomer: `make demo` and `make test`. Everything else is optional.
PY311   ?= python3.11
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
BPYDIR   = $(shell $(PY) -c "import sysconfig;print(sysconfig.get_paths()['platlib'] + '/bpy')" 2>/dev/null)
EXT_CLI  = $(BPYDIR)/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py
DATA    ?= ../shared/data
OUT     ?= demo_out
# Wheels bundled into the extension zip (see blender_manifest.toml).
WHEEL_PKGS := scipy==1.16.3 OpenEXR==3.4.4 pyserial==3.5 threadpoolctl==3.8.0 opencv-python-headless==4.10.0.84 rawpy==0.28.0
WHEEL_PLATFORMS := "manylinux_2_28_x86_64 manylinux_2_17_x86_64 manylinux2014_x86_64" "win_amd64" "macosx_12_0_arm64 macosx_11_0_arm64"

.PHONY: venv test demo package validate bench-import bench-acls bench-decompose bench-normals bench-scale bench-pbr bench-fidelity check-real clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-dev.txt
	@test -x $(PY) || $(PY311) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements-dev.txt
	@touch $(STAMP)

# Two workers, one test file each at a time (the machine has 2 cores; serial it is about 16 min).
test: $(STAMP) package
	@$(PY) -m pytest -q -n 2 --dist loadfile tests; rc=$$?; \
	  if [ $$rc -eq 5 ]; then echo 'make test: pytest collected no tests' >&2; fi; exit $$rc

# The browser test (tests/test_report_browser.py) drives the system's Chromium through
# Playwright (its own browser download is not used). Quick when Chromium is there; as
# root with apt-get it installs Debian's chromium package; otherwise the test skips.
.PHONY: browser
test: browser
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "make browser: installing chromium (apt-get)"; \
	    { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium; } >/dev/null \
	      || echo "make browser: could not install chromium; tests/test_report_browser.py will skip" >&2; \
	  else echo "make browser: no chromium and no root apt-get; tests/test_report_browser.py will skip" >&2; fi

# The capture comes from the virtual gantry: a 10 x 20 plan rendered by Cycles (bpy
# module) on the procedural 3-material plane at 64x64 texels, 1 sample per pixel.
demo: $(STAMP)
	@mkdir -p $(OUT)
	$(PY) -m ist_addon plan --views 10 --lights 20 --out $(OUT)/plan.json --plot $(OUT)/plan.png --force
	$(PY) tools/virtual_gantry.py --plan $(OUT)/plan.json --out $(OUT)/capture --size 64 --samples 1 --force
	$(PY) -m ist_addon inspect $(OUT)/capture --plot $(OUT)/coverage.png --force
	$(PY) -m ist_addon decompose $(OUT)/capture -o $(OUT)/demo.ist --force
	@# the result: plane and sphere at 1024x1024, key light raking, in the exact shading;
	@# --sky-png: the same in the PBR shading (decompose's pbr/ fit) under a sky world, with
	@# bounces, denoised (8 samples)
	$(PY) tools/render_tree.py $(OUT)/demo.ist --out $(OUT)/renders --blend $(abspath $(OUT))/demo.blend \
	  --png $(OUT)/render.png --size 1024 --samples 24 --sky-png $(OUT)/render_sky.png \
	  --sky-samples 8 --asset
	$(PY) -m ist_addon report $(OUT)/demo.ist -o $(OUT)/report --force \
	  --render $(OUT)/render.png --render-sky $(OUT)/render_sky.png
	@echo "demo outputs: plan $(OUT)/plan.json (coverage $(OUT)/plan.png), virtual capture $(OUT)/capture"
	@echo "              (ground truth in truth/), capture coverage $(OUT)/coverage.png,"
	@echo "              shade tree $(OUT)/demo.ist, report $(OUT)/report/index.html,"
	@echo "              Blender scene $(OUT)/demo.blend and its Cycles renders $(OUT)/render.png"
	@echo "              (1024x1024: the sample and a sphere, key light raking, exact shading) and"
	@echo "              $(OUT)/render_sky.png (PBR shading under a sky world), both atop the report"

wheels/.stamp: Makefile blender_manifest.toml
	@rm -rf wheels && mkdir -p wheels     # no stale wheel of an older platform list in the zip
	for plats in $(WHEEL_PLATFORMS); do \
	  args=""; for p in $$plats; do args="$$args --platform $$p"; done; \
	  $(PY) -m pip download -q --disable-pip-version-check --only-binary=:all: --no-deps \
	    --python-version 3.11 --implementation cp $$args -d wheels $(WHEEL_PKGS) || exit 1; \
	done
	@touch $@

package: $(STAMP) wheels/.stamp
	@rm -rf dist && mkdir -p dist
	$(PY) $(EXT_CLI) build --source-dir . --output-dir dist --split-platforms
	for z in dist/*.zip; do $(PY) $(EXT_CLI) validate $$z || exit 1; done

bench-import: $(STAMP)
	$(PY) bench/bench_import.py

bench-acls: $(STAMP)
	$(PY) bench/bench_acls.py

bench-decompose: $(STAMP)
	$(PY) bench/bench_decompose.py

bench-normals: $(STAMP)
	$(PY) bench/bench_normals.py

# Paper scale (issue 16): a cached 512x512, 2,000-image half-float capture, then
# decompose --normals on end to end, by default on a pool of 2 local processes (SCHEDULER=none:
# in one process; local|tcp://HOST:PORT: on Dask).
# The last line has the wall time, peak RSS and normal error.
bench-scale: $(STAMP)
	$(PY) bench/bench_scale.py --scheduler $(or $(SCHEDULER),processes)

# PBR round trips (issue 12): virtual gantry 32x32 -> decompose -> pbr -> Cycles, held-out
# key light and a sky + point lights + cube scene; fit_tree K=4 at 256x256 timed. The
# last line has the figures.
bench-pbr: $(STAMP)
	@mkdir -p $(OUT)
	$(PY) tools/roundtrip_pbr.py --size 32 --time-fit 256 --quiet --json $(OUT)/bench_pbr.json

# Issue 15's figures: the aniso4 gantry sample (separation, tangent error, held-out RMS),
# tools/roundtrip.py at 288 shots for 3 seeds, --terms auto on 30 synthetic captures;
# cached under build/bench_cache. The last line has the figures.
bench-fidelity: $(STAMP)
	$(PY) bench/bench_fidelity.py

check-real: $(STAMP)
	$(PY) tools/check_real.py --data $(DATA)

clean:
	rm -rf dist wheels $(OUT) .pytest_cache
