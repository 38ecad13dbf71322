"""The toolkit as a user installs it: the wheel, in a fresh virtual environment outside the
checkout (the lock file's pins), used from a folder that is not the checkout.

Slow (a fresh environment installs the whole stack from pip's cache: a few minutes).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _tree_digest(root: Path) -> dict[str, str]:
    """{relative path: sha256} of every file under ``root`` except byte-code caches."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and "__pycache__" not in p.parts}


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: int = 600
         ) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(cmd)} → {r.returncode}\n{r.stdout[-3000:]}\n" \
                              f"{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv bin folder, a working folder outside the checkout, env, wheel path)."""
    tmp = tmp_path_factory.mktemp("wheel")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    dist = tmp / "dist"
    _run([sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "-q", "-w", str(dist)],
         cwd=tmp, env=env)
    (wheel,) = dist.glob("boundary_learn-*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], cwd=tmp, env=env)
    _run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "-c",
          str(REPO / "requirements" / "constraints.txt"), str(wheel)], cwd=tmp, env=env,
         timeout=1500)
    work = tmp / "work"
    work.mkdir()
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["XDG_CACHE_HOME"] = str(tmp / "cache")
    return venv / "bin", work, env, wheel


def test_the_wheel_carries_the_models_and_their_cards(installed):
    _, _, _, wheel = installed
    names = zipfile.ZipFile(wheel).namelist()
    shipped = {p.name for p in (REPO / "models").iterdir()
               if p.suffix in (".npz", ".md", ".json")}
    packed = {Path(n).name for n in names if n.startswith("boundary_learn/_model_files/")}
    assert shipped <= packed, shipped - packed
    assert "boundary_learn/robot/profiles/panda.toml" in names


def test_commands_from_outside_the_checkout(installed):
    bindir, work, env, _ = installed
    bl = str(bindir / "boundary-learn")
    py = str(bindir / "python")
    where = _run([py, "-c", "import boundary_learn, boundary_learn.models as m; "
                  "print(boundary_learn.__file__); print(m.bundled_dir())"], work, env)
    pkg_file, data_dir = where.stdout.split()
    assert not Path(pkg_file).is_relative_to(REPO), "imported the checkout, not the wheel"
    assert Path(data_dir).is_dir() and not Path(data_dir).is_relative_to(REPO)
    package = Path(pkg_file).parent
    before = _tree_digest(package)

    assert "0.1.0" in _run([bl, "--version"], work, env).stdout
    info = json.loads(_run([bl, "robot", "info", "--robot", "panda", "--json"], work,
                           env).stdout)
    assert Path(info["profile"]["bundled_models"]["sca"]).parent == Path(data_dir)
    _run([bl, "simulate", "--scenario", "sca-jl", "--duration", "1", "--out", "sim",
          "--no-plots"], work, env)
    m = json.loads((work / "sim" / "metrics.json").read_text())
    assert Path(m["model_files"]["sca"]).parent == Path(data_dir)
    # certify a bundled model with a small N: in place is refused, a copy is written
    r = subprocess.run([bl, "certify", "panda_sca", "--write", "--n", "100"], cwd=work, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--out FILE" in r.stdout + r.stderr
    _run([bl, "certify", "panda_sca", "--n", "200", "--n-search", "200", "--n-uniform", "0",
          "--n-near", "0", "--out", "panda_sca_certified.npz"], work, env)
    assert (work / "panda_sca_certified.npz").is_file()
    b = json.loads(_run([bl, "bench", "controller", "--iterations", "200",
                         "--cvxpy-iterations", "20", "--cvxpy-rebuild-iterations", "5",
                         "--no-variants", "--json"], work, env).stdout)
    assert all("stand-in" not in v for v in b["evaluators"].values()), b["evaluators"]
    _run([bl, "campaign", "--episodes", "1", "--duration", "3", "--out", "camp"], work, env)
    c = json.loads((work / "camp" / "campaign.json").read_text())
    assert c["aggregate"]["episodes"] == 1
    # the README's library example
    lib = _run([py, "-c", _readme_library_example()], work, env)
    assert "tau" in lib.stdout
    assert _tree_digest(package) == before, "a command wrote into the installed package"
    assert not (work / "models").exists()


def _readme_library_example() -> str:
    """The Python block under the README's "Use as a library" heading."""
    text = (REPO / "README.md").read_text()
    head = text.index("## Use as a library")
    start = text.index("```python\n", head) + len("```python\n")
    return text[start:text.index("```", start)]
