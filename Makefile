# lego-min: two commands set up everything from a fresh Debian 12/13 machine.
#   make quickstart   install, show the shipped policy grasping ycb16 objects, then run the pipeline at quick scale
#   make test         install, then the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# The CPU wheel of torch lies on this machine's disk; an unpinned torch would pull a multi-GB CUDA build.
TORCH  ?= torch==2.13.0

export VK_ICD_FILENAMES ?= $(if $(wildcard /usr/share/vulkan/icd.d/lvp_icd.json),$(if $(shell command -v nvidia-smi),,/usr/share/vulkan/icd.d/lvp_icd.json),)

.PHONY: install quickstart test test-fast chapters notebooks notebook doctor clean

install: $(STAMP)

$(STAMP): pyproject.toml scripts/setup_system.sh
	bash scripts/setup_system.sh
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install -q "$(TORCH)"
	$(BIN)/python -m pip install -q -e ".[lerobot,notebook]"  # extras: `lego-min export lerobot`, Jupyter (and their tests)
	touch $(STAMP)

# The shipped course policy on four ycb16 objects (the table and an MP4 per trial under data/quickstart/shipped),
# chapter 1's printable set (the paper's 250 toys as STL, the gallery, the meshcat page), then the whole
# pipeline (toys -> demos -> pretraining -> features -> training -> evaluation -> report) at quick scale.
quickstart: $(STAMP)
	$(BIN)/lego-min quickstart
	$(BIN)/lego-min toys --set paper
	$(BIN)/lego-min pipeline --profile quick

test: $(STAMP)
	$(BIN)/python -m pytest -q -m "not graded"

# The unit tests only, without the simulator-heavy ones.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

chapters: $(STAMP)
	$(BIN)/lego-min course build

notebooks: $(STAMP)
	$(BIN)/lego-min course notebook

# Your own copies of the chapters in work/ (scripts and paired notebooks; kept if they exist), opened in JupyterLab.
# Answers saved in a notebook are graded by `lego-min grade N`.
notebook: $(STAMP)
	$(BIN)/lego-min course start
	$(BIN)/jupyter lab --notebook-dir=work

doctor: $(STAMP)
	$(BIN)/lego-min doctor

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
