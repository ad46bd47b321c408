"""The documentation site builds without a warning and documents every public symbol."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("swarm_cover_env", "baselines", "agents")
SKIP_MODULES = ("swarm_cover_env.__main__",)


def _public_symbols() -> set[str]:
    """``module.name`` of every name a module of the packages exports and defines itself."""
    names = set()
    for package in PACKAGES:
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, prefix=f"{package}."):
            if info.name in SKIP_MODULES or info.name.split(".")[-1].startswith("_"):
                continue
            try:
                module = importlib.import_module(info.name)
            except ImportError:  # an optional framework (ray) missing: mocked in the docs
                continue
            for name in getattr(module, "__all__", ()):
                obj = getattr(module, name)
                if getattr(obj, "__module__", info.name) == info.name:
                    names.add(f"{info.name}.{name}")
    return names


@pytest.mark.slow
def test_docs_build_with_no_warning_and_list_every_public_symbol(tmp_path):
    pytest.importorskip("sphinx")
    pytest.importorskip("furo")
    pytest.importorskip("myst_parser")
    out = tmp_path / "html"
    done = subprocess.run(
        [sys.executable, "-m", "sphinx", "-b", "html", "-q", "-W", "--keep-going"]
        + ["-d", str(tmp_path / "doctrees"), str(ROOT / "docs"), str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    from sphinx.util.inventory import InventoryFile

    with (out / "objects.inv").open("rb") as handle:
        inventory = InventoryFile.load(handle, "", lambda base, uri: uri)
    documented = {name for kind in inventory.values() for name in kind}
    missing = sorted(_public_symbols() - documented)
    assert not missing, f"not in the API reference: {missing[:20]}"
    for page in ("index", "api", "design", "model", "learned-vs-analytic"):
        assert (out / f"{page}.html").is_file(), page
