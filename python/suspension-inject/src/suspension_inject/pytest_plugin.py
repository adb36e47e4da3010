"""pytest plugin (entry point pytest11, loaded when the package is installed): scenario files as
tests. A `.toml` file with a top-level [scenario] table is collected as one test, which passes
when every expectation holds; the plant's own scenario files (no [scenario] table) are not.

    pytest scenarios/faults/ --inject-can vcan0 [--inject-plant-can vcan1] [--inject-out DIR]

Without the interfaces the tests are skipped; an invalid file is a failed test with the
validation error."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest


def pytest_addoption(parser):
    g = parser.getgroup("suspension-inject", "scenario files as tests")
    g.addoption("--inject-can", default=None, help="the ECU's interface (default: the file's, else vcan0)")
    g.addoption("--inject-plant-can", default=None, help="the plant's interface (default: the file's, else vcan1)")
    g.addoption("--inject-out", default="inject-runs", help="reports go to DIR/<file name>/ (default inject-runs)")


def _is_scenario(path: Path) -> bool:
    try:
        return isinstance(tomllib.loads(path.read_text()).get("scenario"), dict)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return path.name.startswith("scenario")  # a broken scenario file should fail, not vanish


def pytest_collect_file(parent, file_path: Path):
    if file_path.suffix == ".toml" and _is_scenario(file_path):
        return ScenarioFile.from_parent(parent, path=file_path)
    return None


class ScenarioFile(pytest.File):
    def collect(self):
        yield ScenarioItem.from_parent(self, name=self.path.stem)


class ScenarioFailed(Exception):
    pass


class ScenarioItem(pytest.Item):
    def runtest(self):
        from .scenario import ScenarioError, load

        try:
            sc = load(self.path)
        except ScenarioError as e:
            raise ScenarioFailed(str(e)) from None
        from . import report, runner

        opt = self.config.getoption
        ecu_can = opt("--inject-can") or sc.ecu_can
        plant_can = opt("--inject-plant-can") or sc.plant_can
        try:
            res = runner.run(sc, Path(opt("--inject-out")) / self.path.stem, ecu_can=ecu_can, plant_can=plant_can)
        except runner.SetupError as e:
            pytest.skip(f"cannot run here: {e}")
        page = report.write(res)
        if not res.passed:
            lines = [f"{'pass' if o.passed else 'FAIL'}  {o.expect.label}: {o.measured}"
                     + (f" ({o.problem})" if o.problem else "") for o in res.outcomes]
            if res.error:
                lines.append(f"run broke off: {res.error}")
            raise ScenarioFailed("\n".join(lines + [f"report: {page}"]))

    def repr_failure(self, excinfo):
        if isinstance(excinfo.value, ScenarioFailed):
            return str(excinfo.value)
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return self.path, 0, f"scenario {self.path.name}"
