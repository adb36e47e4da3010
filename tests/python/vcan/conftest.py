from pathlib import Path

import pytest


def pytest_collection_modifyitems(config, items):
    if Path("/sys/class/net/vcan0").exists():
        return
    skip = pytest.mark.skip(reason="vcan0 does not exist here: run through tests/vm/run.sh "
                                   "(the VM tier of ./scripts/test.sh) or create vcan0")
    here = Path(__file__).resolve().parent
    for item in items:
        if here in Path(item.fspath).resolve().parents:
            item.add_marker(skip)


_RAN = {"vcan": False}


def pytest_sessionstart(session):
    """Measurements and the fault table are of this run only."""
    if Path("/sys/class/net/vcan0").exists():
        from canlib.report import FAULT_RESULTS, MEASUREMENTS

        for f in (FAULT_RESULTS, MEASUREMENTS):
            f.unlink(missing_ok=True)
        _RAN["vcan"] = True


def pytest_terminal_summary(terminalreporter):
    if _RAN["vcan"]:
        from canlib.report import print_summary

        print_summary(terminalreporter.write_line)
