# The two commands of the README: `make demo` (the main job on a bundled bag) and `make test`.
# `make test`: ruff, mypy over the package ([mypy] in setup.cfg), pytest.
# Each sets up .venv with what this machine is missing (scripts/setup.sh); a second run installs nothing.
PY := .venv/bin/python
# Compile the numba kernels into their disk cache once (about a minute of CPU; a few seconds when warm), so that
# pytest, the node processes the tests start and the --jobs workers load them instead of each compiling them.
WARM := $(PY) -m flexmanip_estimator.estimation.kernel --warm
BAG ?= bags/gentle
PARAMS ?= config/paper_rig.yaml

.PHONY: demo test lint bench bags clean

demo:
	@scripts/setup.sh base
	@mkdir -p out
	@$(WARM)
	$(PY) -m flexmanip_estimator.replay.cli $(BAG) --params $(PARAMS) --json out/demo.json --plot out/demo.png

# pytest in two runs at once: the tests that only compute (no live ROS node, no timing) on PYTEST_WORKERS processes
# (pytest-xdist, one test file per worker at a time) at nice 19, beside the files with live nodes, players and bag
# replays through a node at normal priority: the live tests mostly wait (real-time playback, discovery), and the
# computing ones take only the CPU they leave, so the live tests never see more than what a busy process costs.
# The computing run's output is printed after the live run's.
# test/package/test_make_test.py checks that every test file is in exactly one of the two lists.
TESTS_PARALLEL := test/model test/estimation test/baselines test/sim test/validation \
	test/replay/test_plot.py test/replay/test_replay_bulk.py test/replay/test_robust_replay.py \
	test/package/test_benchmark_doc.py test/package/test_interfaces_doc.py test/package/test_layout.py \
	test/package/test_make_test.py \
	test/package/test_package_xml.py test/package/test_params_paper_rig.py test/package/test_readme.py \
	test/package/test_robust_security.py
TESTS_SERIAL := test/ros test/replay/test_replay_acceptance.py test/replay/test_replay_cli.py \
	test/replay/test_replay_multi.py test/package/test_package_colcon.py test/package/test_launch_file.py
PYTEST_WORKERS ?= 2

test:
	@scripts/setup.sh test
	@$(WARM) & warm=$$!; $(PY) -m ruff check . && $(PY) -m mypy; rc=$$?; wait $$warm && exit $$rc
	@mkdir -p out
	@nice -n 19 $(PY) -m pytest -q --durations=10 -n $(PYTEST_WORKERS) --dist loadfile $(TESTS_PARALLEL) > out/test_computing.log 2>&1 & \
	par=$$!; $(PY) -m pytest -q --durations=10 $(TESTS_SERIAL); live=$$?; wait $$par; comp=$$?; cat out/test_computing.log; \
	echo "make test: live tests exit $$live, computing tests exit $$comp"; [ $$live -eq 0 ] && [ $$comp -eq 0 ]

bench:
	@scripts/setup.sh test
	@$(WARM)
	$(PY) bench/run_all.py

bags:
	@scripts/setup.sh test
	$(PY) -m flexmanip_estimator.sim.make_bags

clean:
	rm -rf build install log out .pytest_cache .ruff_cache

# Validation on the seeded family of simulated recordings (flexmanip_estimator/validation, issue 12).
# `validate` is the held-out run (the held-out half + the long static recording, run once), then the bundled
# bags; `validate-dev` is the development half. Each rewrites its section of docs/validation.md (and
# `validate` the README's results table from it), with the commit measured: commit the result. The scoring
# exits 1 when a recording misses a target; the record is written all the same, and make fails after it.
# Recordings are generated into out/family/ (cached by config hash).
JOBS ?= 2
COMMIT = $(shell git describe --always --dirty --abbrev=12 2>/dev/null || echo unknown)
RECORD := $(PY) -m flexmanip_estimator.validation.record
.PHONY: validate validate-dev
validate:
	@scripts/setup.sh test
	@$(WARM)
	$(PY) -m flexmanip_estimator.validation heldout static --jobs $(JOBS) --variants model,naive,paper \
		--commit "$(COMMIT)" --json out/validate_heldout.json --markdown out/validate_heldout.md; rc=$$?; \
	[ $$rc -le 1 ] && $(RECORD) json out/validate_heldout.json && $(RECORD) bags --commit "$(COMMIT)" && \
		$(RECORD) readme && exit $$rc

validate-dev:
	@scripts/setup.sh test
	@$(WARM)
	$(PY) -m flexmanip_estimator.validation dev static --jobs $(JOBS) --variants model,naive,paper \
		--commit "$(COMMIT)" --json out/validate_dev.json --markdown out/validate_dev.md; rc=$$?; \
	[ $$rc -le 1 ] && $(RECORD) json out/validate_dev.json && exit $$rc

# The heavy sub-family (issue 21: links of 60-120 g, its own seed; heavy_dev even indices, heavy_heldout odd), both
# halves in one record section (the held-out half is only to be looked at once a change is final).
.PHONY: validate-heavy
validate-heavy:
	@scripts/setup.sh test
	@$(WARM)
	$(PY) -m flexmanip_estimator.validation heavy_dev heavy_heldout --jobs $(JOBS) --variants model,naive,paper \
		--commit "$(COMMIT)" --json out/validate_heavy.json --markdown out/validate_heavy.md; rc=$$?; \
	[ $$rc -le 1 ] && $(RECORD) json out/validate_heavy.json && $(RECORD) readme && exit $$rc

# Sensor faults (issue 20): the long rest then motion (two 70 s MuJoCo recordings, cached in out/family/), the
# fault-injection table on the bundled vigorous bag (docs/faults.md) and on every family recording; each exits 1
# when a target is missed.
.PHONY: validate-faults
validate-faults:
	@scripts/setup.sh test
	@$(WARM)
	$(PY) -m flexmanip_estimator.validation.longrest --json out/validate_longrest.json
	$(PY) -m flexmanip_estimator.validation.faults bags/vigorous --json out/validate_faults.json \
		--markdown out/validate_faults.md
	$(PY) -m flexmanip_estimator.validation.faults --family all --json out/validate_faults_family.json

# λ's σ against the truth (issue 21; docs/validation.md, "How honest σ is"): coverage of ±2σ overall, per σ quartile and
# per window, and what a perfectly calibrated σ would score on the same recordings (exits 1 on a calibration miss).
.PHONY: validate-sigma
validate-sigma:
	@scripts/setup.sh test
	@$(WARM)
	$(PY) -m flexmanip_estimator.validation.calibration_ceiling bundled dev heldout --jobs $(JOBS) \
		--json out/calibration_ceiling.json | tail -4
	$(PY) -m flexmanip_estimator.validation.calibration bundled dev heldout --jobs $(JOBS) --json out/calibration.json

# The model floor (issue 21): the contact model fed the MuJoCo rig's true states (no filter, no noise) on 76 g and
# 120 g links, against a refined reference (40 segments, half step) and its own discretisation error (56 / quarter);
# exits 1 when a lateral floor misses its target (4 mN / 6 mN).
.PHONY: validate-floor
validate-floor:
	@scripts/setup.sh test
	@$(WARM)
	$(PY) -m flexmanip_estimator.validation.floor --masses 0.076 0.12 | tee out/validate_floor.jsonl

# The long/soft sub-family (family.draw_long: L 0.30-0.35 m, EI 3e-4-1.2e-3 N m^2, vigorous, 5 s): the estimator on
# it, and the model floor of each draw's own recording, all three axes and per tip
# deflection ratio (~2 min of CPU per draw; docs/model.md, "Known limits").
.PHONY: validate-long
validate-long:
	@scripts/setup.sh test
	@$(WARM)
	$(PY) -m flexmanip_estimator.validation long --jobs $(JOBS) --variants model --json out/validate_long.json \
		--markdown out/validate_long.md; rc=$$?; \
	$(PY) -m flexmanip_estimator.validation.floor --long --no-reference-check | tee out/validate_floor_long.jsonl; \
	exit $$rc

# Reference outputs (flexmanip_estimator/validation/reference.py, test/data/reference/): every input message's
# outcome and every estimate's λ, (a, b), (ȧ, ḃ), cond of the bundled bags and the 12 dev recordings.
# `reference-check`: the current code against them (λ to 1e-9 N, (a, b) to 1e-9 m, outcomes and counters exact;
# REF_ALLOWED=FILE excuses named outcome flips, a YAML list of {recording, stamp_ns, role, reason}).
# `reference-record`: ONLY in the commit of a change that moves λ, with the measured reason (how much, why) in
# that commit's message; never to make a failing check pass.
REF_DIR ?= test/data/reference
REF_ALLOWED ?=
.PHONY: reference-check reference-record
reference-check:
	@scripts/setup.sh test
	@$(WARM)
	$(PY) -m flexmanip_estimator.validation.reference check --ref $(REF_DIR) bundled dev \
		$(if $(REF_ALLOWED),--allowed $(REF_ALLOWED))

reference-record:
	@scripts/setup.sh test
	@$(WARM)
	FLEXMANIP_COMMIT="$(COMMIT)" $(PY) -m flexmanip_estimator.validation.reference record --out $(REF_DIR) bundled dev
