"""The files the mock ships: the airframe YAML files it flies (``configs/``).

In the repository ``configs`` here is a symbolic link to the top-level ``configs/`` (the
one copy users read and copy from, the same files the client designs for); a wheel
carries the files themselves (``[tool.setuptools.package-data]`` in ``pyproject.toml``).
The file format is shared with the client as the wire is; the reader is the mock's own
(:mod:`sitl_mock.airframe`).
"""

from __future__ import annotations

from pathlib import Path

#: the airframe files shipped with the mock
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
