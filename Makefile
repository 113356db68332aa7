# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Stock ROS 2 command-line tools (ros2 launch/topic/param/...; no wheels exist) from the shared
# workspace folder, when it is there: ../shared/ros2-tools/install.sh (unmodified upstream sources).
ROS2_TOOLS ?= $(firstword $(wildcard ../shared/ros2-tools/install.sh ../../shared/ros2-tools/install.sh))
TOOLS_STAMP := $(VENV)/.ros2-tools
# DDS never leaves loopback; a per-run domain keeps parallel runs apart.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( $$$$ % 200 + 20 )))
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
export MPLBACKEND := Agg

.PHONY: venv tools demo test test-ros2 lint bench clean

venv: $(STAMP) tools

$(STAMP): setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[ros,test,build,foxglove]" --config-settings editable_mode=compat
	touch $(STAMP)

# once per venv (the stamp); without ../shared/ros2-tools the tests that need the tools skip
tools: $(STAMP)
ifneq ($(ROS2_TOOLS),)
tools: $(TOOLS_STAMP)
$(TOOLS_STAMP): $(STAMP) $(ROS2_TOOLS)
	$(ROS2_TOOLS) $(VENV)
	touch $(TOOLS_STAMP)
endif

demo: $(STAMP)
	$(VENV)/bin/panel-flutter demo --out out/demo

# the numerical core and the nodes over real DDS (< 5 min idle); the stock-tool tests: make test-ros2
test: venv
	$(PY) -m pytest -q -m "not slow and not ros2cli" test

# stock ros2 launch/topic/param/service/interface/run against a colcon-built workspace (~3 min)
test-ros2: venv
	$(PY) -m pytest -q -m "ros2cli and not slow" test

lint: $(STAMP)
	$(VENV)/bin/ruff check panel_flutter_ros test bench

bench: $(STAMP)
	$(PY) -m pip install -q -e ".[bench]" --config-settings editable_mode=compat
	for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf build install log out .pytest_cache
