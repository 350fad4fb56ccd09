"""Shared fixtures and markers of the test suite (run with ``--strict-markers``, see pyproject.toml).

Markers
-------
tools(*names)
    The test needs these programs on PATH (a C compiler, ``clang``,
    ``arm-none-eabi-gcc``, ``qemu-system-arm``, ``nm``, ``chromium``).  A missing one is a
    failure that says how to install it (``scripts/install-system-tools.sh``,
    which ``make test`` and CI run first), never a silent skip.
docs
    The test builds the documentation site (MkDocs) or checks what its pages quote; it runs in
    the default ``make test`` (the ``dev`` extra includes the ``docs`` extra).
rl_train
    The test needs Stable-Baselines3 and PyTorch (the ``rl-train`` extra, not part of ``dev``).  It
    is deselected unless the ``-m`` expression names it: ``pytest -m rl_train tests/test_envs_sb3.py``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from amv_codegen.runtime.model import load_model

#: what `tools("cc")` accepts as a C compiler
_C_COMPILERS = ("cc", "gcc", "clang")


def pytest_configure(config):
    config.addinivalue_line("markers", "tools(*names): programs the test needs on PATH (missing = failure)")
    config.addinivalue_line("markers", "docs: builds the documentation site or checks the numbers its pages quote")
    config.addinivalue_line("markers", "rl_train: needs Stable-Baselines3 and PyTorch (the rl-train extra); "
                                       "deselected unless -m names it")


def pytest_collection_modifyitems(config, items):
    # the rl-train extra is not installed by `make test`: its tests run only when asked for by name
    if "rl_train" in (config.option.markexpr or ""):
        return
    kept = [it for it in items if it.get_closest_marker("rl_train") is None]
    if len(kept) < len(items):
        config.hook.pytest_deselected(items=[it for it in items if it.get_closest_marker("rl_train") is not None])
        items[:] = kept


def _missing(name: str) -> bool:
    if name == "cc":
        return not any(shutil.which(c) for c in _C_COMPILERS)
    return shutil.which(name) is None


def pytest_runtest_setup(item):
    for mark in item.iter_markers("tools"):
        missing = [t for t in mark.args if _missing(t)]
        if missing:
            pytest.fail(f"needs {', '.join(missing)} on PATH: run `bash scripts/install-system-tools.sh` "
                        "(make test does) or install the Debian packages it names", pytrace=False)


@pytest.fixture(scope="session")
def model():
    """The bundled benchmark model (generated/pelican_2dof), loaded once for the session."""
    return load_model()


@pytest.fixture(scope="session")
def quadx():
    """The quadrotor-X variant of the benchmark with its rotors (generated/pelican_2dof_quadx)."""
    from amv_codegen.runtime.model import default_model_dir

    return load_model(default_model_dir().parent / "pelican_2dof_quadx")


@pytest.fixture(scope="session")
def tilted_hexa(tmp_path_factory):
    """tests/models/hexa_tilted_rotors.toml (six rotors tilted +-20 deg), derived once for the session."""
    root = Path(__file__).resolve().parents[1]
    out = tmp_path_factory.mktemp("tilted_hexa")
    subprocess.run([sys.executable, "-m", "derive", str(root / "tests" / "models" / "hexa_tilted_rotors.toml"),
                    "--out", str(out), "--quiet"], check=True, cwd=root)
    return load_model(out / "hexa_tilted_rotors")


@pytest.fixture(scope="session")
def borinot():
    """Borinot on its hexarotor (generated/borinot), loaded once for the session."""
    from amv_codegen.runtime.model import default_model_dir

    return load_model(default_model_dir().parent / "borinot")


@pytest.fixture(scope="session")
def parametric_model(tmp_path_factory):
    """The benchmark model derived with ``--parametric-inertia`` (its inertial parameters are a run input), loaded once."""
    root = Path(__file__).resolve().parents[1]
    out = tmp_path_factory.mktemp("parametric")
    subprocess.run([sys.executable, "-m", "derive", str(root / "src" / "amv_codegen" / "models" / "pelican_2dof.toml"),
                    "--out", str(out), "--parametric-inertia", "--quiet"], cwd=root, check=True, capture_output=True, text=True)
    return load_model(out / "pelican_2dof")


@pytest.fixture(scope="session")
def derived_test_model(tmp_path_factory):
    """``get(name)``: ``tests/models/<name>.toml`` derived on its first request and loaded (CasADi backend), once per session.

    The serialized CasADi functions evaluate the same graphs as the generated C
    (``test_model_properties``); compiling every kernel of every test arm would cost minutes.
    """
    root = Path(__file__).resolve().parents[1]
    models: dict = {}

    def get(name: str):
        if name not in models:
            out = tmp_path_factory.mktemp(f"derived_{name}")
            subprocess.run([sys.executable, "-m", "derive", str(root / "tests" / "models" / f"{name}.toml"),
                            "--out", str(out), "--quiet"], check=True, cwd=root)
            models[name] = load_model(out / name, backend="casadi")
        return models[name]

    return get


#: The example scripts (examples/<name>.py, one per tutorial) and whether the tests run them in quick mode:
#: the cheap ones run as the tutorials show them (so their numbers can be checked), the long ones shortened.
EXAMPLES = {"reach": False, "trajectory": False, "rotors": False, "wind_and_faults": False, "urdf_import": False,
            "rl_reach": False, "firmware": True, "sweep_dask": True, "stability_tuning": True}

#: The example scripts that are benchmarks, not run by the tests (docs/rl.md quotes their numbers and command).
BENCHMARK_EXAMPLES = {"train_ppo"}


@pytest.fixture(scope="session")
def example_runs(tmp_path_factory):
    """Every example run once into ``<tmp>/figures/<name>/``: name -> (output directory, its numbers.json, the process).

    The examples' figures are what the tutorials show; the documentation build uses this
    directory as its ``docs/figures/``.
    """
    import json
    import os

    root = Path(__file__).resolve().parents[1]
    figures = tmp_path_factory.mktemp("examples") / "figures"
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(
        [str(root / "src"), str(root)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    env.pop("AMV_EXAMPLES_QUICK", None)
    runs = {}
    for name, quick in EXAMPLES.items():
        out = figures / name
        proc = subprocess.run([sys.executable, str(root / "examples" / f"{name}.py"), "--out", str(out),
                               *(["--quick"] if quick else [])], cwd=figures.parent, env=env, capture_output=True,
                              text=True, timeout=1200)
        numbers = json.loads((out / "numbers.json").read_text()) if (out / "numbers.json").exists() else None
        runs[name] = (out, numbers, proc)
    return runs
