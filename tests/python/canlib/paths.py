"""Where the test tier keeps its files (the library is the suspension_inject package)."""

from __future__ import annotations

from suspension_inject.paths import REPO_ROOT

ARTIFACTS = REPO_ROOT / "tests" / "artifacts"
TOOLS = REPO_ROOT / "tests" / "python" / "tools"
