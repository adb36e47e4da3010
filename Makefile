# Convenience targets; the one test command is ./scripts/test.sh.
.PHONY: test test-quick vm-test vm-shell bench-ratio setup

test:
	./scripts/test.sh

test-quick:
	./scripts/test.sh --no-vm

vm-test:
	./scripts/test.sh --vm-only

vm-shell:
	./tests/vm/shell.sh

bench-ratio:
	./scripts/bench-ratio.sh

setup:
	./scripts/setup.sh
