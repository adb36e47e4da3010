"""docs/DIAGNOSTICS.md is what scripts/diag-table.py makes of dbc/diagnostics.toml."""

import subprocess
import sys

from suspension_inject.dbc import REPO_ROOT


def test_diagnostics_doc_is_generated_from_the_description():
    r = subprocess.run([sys.executable, str(REPO_ROOT / "scripts" / "diag-table.py"), "--check"])
    assert r.returncode == 0, "docs/DIAGNOSTICS.md is stale: run python3 scripts/diag-table.py"
