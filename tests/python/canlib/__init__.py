"""Helpers of the python-can / cantools test tier only (measurements, the tier's summary, the
systemd unit and watchdog emulation, generators). The library they build on, the DBC-driven E2E
encoder and judge, the can-gw fault injector, the node launcher and the capture analysis, is
the suspension_inject package (python/suspension-inject, installed into .venv by
scripts/setup.sh). Submodules import lazily."""
