"""The package installs: a wheel built from the source carries its configs and missions,
and every command runs from an installed copy in a fresh venv, outside the repository.

The data are found with ``importlib.resources`` (``ibsmc_offboard/data``). In the
repository ``ibsmc_offboard/data/configs`` and ``.../missions`` are links to the
top-level ``configs/`` and ``missions/`` (one copy of each file); the wheel must hold
every one of those files, byte for byte.

Speed: installing numpy, matplotlib and MAVSDK into a fresh venv takes about 70 s on
the 2-core CI machine, so the fresh venv (no system site-packages, no pip) gets the
wheel itself with ``--no-deps`` and finds the *dependencies* through one ``.pth`` line
naming the running interpreter's site-packages. A ``.pth`` path line does not run the
``.pth`` files in that directory, so an editable install of this project there is not
seen; each check asserts that ``ibsmc_offboard`` and ``sitl_mock`` were imported from
the fresh venv. The venv is built once per session.
"""

from __future__ import annotations

import json
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from ibsmc_offboard.data import CONFIG_DIR, MISSIONS_DIR

REPO = Path(__file__).resolve().parents[2]
TOP = {"configs": REPO / "configs", "missions": REPO / "missions"}
# What a source tree copy leaves out: local state, never part of a build.
_IGNORE = shutil.ignore_patterns(".git", ".venv", "out", "build", "*.egg-info", "__pycache__",
                                 ".pytest_cache", ".mypy_cache", ".ruff_cache", ".hypothesis")


def test_packaged_data_are_the_top_level_folders() -> None:
    """In the source tree the package's data are the user-facing top-level folders."""
    assert CONFIG_DIR.resolve() == TOP["configs"].resolve()
    assert MISSIONS_DIR.resolve() == TOP["missions"].resolve()
    assert sorted(p.name for p in CONFIG_DIR.glob("*.yaml"))
    assert sorted(p.name for p in MISSIONS_DIR.glob("*.yaml"))


@pytest.fixture(scope="session")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """(wheel, venv bin directory, a working directory outside the repository)."""
    root = tmp_path_factory.mktemp("install")
    src = root / "src"
    shutil.copytree(REPO, src, symlinks=True, ignore=_IGNORE)
    wheels = root / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet",
                    "--wheel-dir", str(wheels), str(src)], check=True, cwd=root)
    (wheel,) = wheels.glob("ibsmc_offboard-*.whl")
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet",
                    "--no-deps", "--no-index", str(wheel)], check=True, cwd=root)
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()"
                              "['purelib'])"], check=True, capture_output=True,
                             text=True).stdout.strip()
    deps = [*site.getsitepackages(), site.getusersitepackages()]
    (Path(purelib) / "_test_deps.pth").write_text(
        "".join(f"{d}\n" for d in deps if Path(d).is_dir()))
    work = root / "elsewhere"
    work.mkdir()
    return wheel, venv / "bin", work


def _run(cmd: list[str], cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)


@pytest.mark.e2e
def test_wheel_holds_every_config_and_mission(installed: tuple[Path, Path, Path]) -> None:
    wheel, _, _ = installed
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for folder, top in TOP.items():
            files = sorted(top.glob("*.yaml"))
            assert files, top
            for f in files:
                member = f"ibsmc_offboard/data/{folder}/{f.name}"
                assert member in names, f"{member} missing from {wheel.name}"
                assert z.read(member) == f.read_bytes(), member
        # the mock's own copy of the airframe files (sitl_mock/data/configs, a link here)
        airframes = sorted(TOP["configs"].glob("airframe_*.yaml"))
        assert airframes
        for f in airframes:
            member = f"sitl_mock/data/configs/{f.name}"
            assert member in names, f"{member} missing from {wheel.name}"
            assert z.read(member) == f.read_bytes(), member


@pytest.mark.e2e
def test_installed_package_imports_from_the_venv(installed: tuple[Path, Path, Path]) -> None:
    _, bin_dir, work = installed
    r = _run([str(bin_dir / "python"), "-c",
              "import json, ibsmc_offboard, sitl_mock\n"
              "from ibsmc_offboard.data import CONFIG_DIR, MISSIONS_DIR\n"
              "from ibsmc_offboard.params import load_airframe\n"
              "from sitl_mock.config import DEFAULT_AIRFRAME\n"
              "from ibsmc_offboard.simflight import STADIUM\n"
              "print(json.dumps([ibsmc_offboard.__file__, sitl_mock.__file__, str(CONFIG_DIR),"
              " str(MISSIONS_DIR), str(DEFAULT_AIRFRAME), str(STADIUM),"
              " load_airframe().name]))"], work)
    assert r.returncode == 0, r.stderr
    *paths, name = json.loads(r.stdout)
    venv = bin_dir.parent.resolve()
    for p in paths:
        assert Path(p).resolve().is_relative_to(venv), p
        assert not Path(p).resolve().is_relative_to(REPO), p
        assert Path(p).exists(), p
    assert name


@pytest.mark.e2e
def test_every_command_runs_installed(installed: tuple[Path, Path, Path]) -> None:
    _, bin_dir, work = installed
    for cmd in ("ibsmc-fly", "ibsmc-sim", "ibsmc-replicate", "ibsmc-report", "ibsmc-gcs"):
        r = _run([str(bin_dir / cmd), "--help"], work)
        assert r.returncode == 0, f"{cmd} --help: {r.stderr}"
        assert "usage:" in r.stdout, cmd
    # The mock on its packaged default airframe, one simulated second at full speed.
    r = _run([str(bin_dir / "ibsmc-sim"), "--duration", "1", "--speed", "0",
              "--offboard-port", "0", "--no-gcs"], work)
    assert r.returncode == 0, r.stderr
    assert "stopped at t=1.00 s" in r.stdout + r.stderr
    # ibsmc-fly plans the packaged stadium with the packaged airframe and gains.
    stadium = bin_dir.parent / "lib"
    (mission,) = stadium.glob("python3*/site-packages/ibsmc_offboard/data/missions/stadium.yaml")
    r = _run([str(bin_dir / "ibsmc-fly"), str(mission), "--dry-run",
              "--origin", "24.968,121.19,30"], work)
    assert r.returncode == 0, r.stderr
    assert [w["name"] for w in json.loads(r.stdout)["waypoints"]][:2] == ["P1", "P2"]
    # The replication on the packaged paper airframe and gains (default paths), briefly.
    r = _run([str(bin_dir / "ibsmc-replicate"), "--duration", "0.2", "--control-rate", "200",
              "--no-figures", "--json", "--out", str(work / "rep")], work)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["reading"] == "literal"
