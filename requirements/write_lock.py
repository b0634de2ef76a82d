"""Write the lock of the versions the suite just passed with (``make lock``).

Run by the interpreter of the venv that ``make test-latest`` made and tested: its ``pip
freeze`` (editable installs left out) under a header that says where it was made. ``make demo``
and ``make test`` install with the lock as pip constraints (``pip install -c``), so a package
the lock does not list (another platform's dependency) is still resolved from pyproject's
ranges.
"""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path


def main(out: str) -> None:
    freeze = subprocess.run(
        [sys.executable, "-m", "pip", "freeze", "--exclude-editable"],
        check=True, capture_output=True, text=True,
    ).stdout  # fmt: skip
    header = (
        "# The exact versions the whole test suite passed with: `make lock` (pip freeze of\n"
        "# the venv that `make test-latest` made and tested). `make demo` and `make test`\n"
        "# install with this file as pip constraints; `pip install .` uses pyproject's ranges.\n"
        f"# Made with Python {platform.python_version()} on {platform.system()} "
        f"{platform.machine()}.\n"
    )
    Path(out).write_text(header + freeze)
    print(f"wrote {out}: {len(freeze.splitlines())} pinned packages")


if __name__ == "__main__":
    main(sys.argv[1])
