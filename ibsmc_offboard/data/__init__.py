"""The configuration and mission files shipped inside the package.

``configs/`` (airframes, gains) and ``missions/`` are found with :mod:`importlib.resources`,
so every default path works from an installed wheel as from the source tree. In the
repository the two folders here are symbolic links to the top-level ``configs/`` and
``missions/``, the one copy users read and copy from; the wheel carries the files
themselves (``[tool.setuptools.package-data]`` in ``pyproject.toml``, checked by
``tests/e2e/test_install.py``).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

#: The package's own data folder (a real directory in both the source tree and a wheel).
DATA_DIR = Path(str(files(__name__)))
CONFIG_DIR = DATA_DIR / "configs"
MISSIONS_DIR = DATA_DIR / "missions"
